# Lemmas 1 and 3
c_rule: fixed              # fixed | pseudo_inverse | transpose
C: [[1.0, 1.0]]            # the paper's C_i
theta_margin: 0.005        # Theta_i = (1 + margin) * bound of eq. Theta (20.1 for Gamma = 20)
boundary_layer: 0.0        # 0 = the paper's discontinuous law
