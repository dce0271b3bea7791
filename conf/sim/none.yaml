# No closed-loop simulation (design only).
enabled: false
