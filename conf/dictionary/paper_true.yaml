# The true 6-term dictionary of eq. New (for comparisons)
kind: paper_true
