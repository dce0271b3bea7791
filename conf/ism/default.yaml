# Lemmas 1 and 3
c_rule: auto               # auto (C below if given, else the paper's [1 1] for n = 2, m = 1, where C B > 0; otherwise pseudo_inverse) | fixed | pseudo_inverse | transpose
C: null                    # an explicit m x n C_i (the paper experiments set [[1.0, 1.0]])
theta_margin: 0.005        # Theta_i = (1 + margin) * bound of eq. Theta (20.1 for Gamma = 20)
boundary_layer: 0.0        # 0 = the paper's discontinuous law
b_estimator: lemma         # lemma (eq. lemma_B, the paper) | joint (both trajectories, for noisy data)
region: 0.0                # ISM operating box |x_ij| <= region: precision screen of the data (0 = off)
region_safety: 5.0         # accept when the predicted sliding mismatch <= eta_i / region_safety
theta_rule: paper          # paper (eq. Theta) | robust: Theta_i also covers the predicted mismatch over ism.region (noisy data)
prescreen: true            # with region > 0: predict the screen from the data before the SDP (false: solve every SDP first)
