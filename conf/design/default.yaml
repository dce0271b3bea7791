# Theorem 2 SDP + Algorithm 1
kappa: 1.0                 # kappa_i > 0
mu: 1.0                    # mu_i > 0
formulation: eliminated    # eliminated | literal (eliminated, direct interface, n >= 4: the SDP in Phi alone, Gamma in closed form; same optimum)
objective: max_alpha1      # max_alpha1 | feasibility
lmi_margin: 1.0e-6         # strict LMI margin eps
cond_cap: 100.0            # cap on cond(Phi_i) for max_alpha1
rank_tol: 1.0e-13          # relative singular-value threshold for rank(Delta_i)
residual_tol: 1.0e-6       # data equations (Lemma 1) relative residual
eq_tol: 1.0e-8             # a-posteriori equality residuals (bound the nonlinearity-cancellation error of K_i)
max_iter: 200              # Clarabel iterations
max_rounds: 5              # Algorithm 1 "collect again" rounds
T_growth: 2.0              # T grows by this factor each round
interface: direct          # direct (eliminated SDP assembled by hand, straight to Clarabel) | cvxpy (DPP-compiled)
b_tol: 1.0e-6              # relative check of the B_i estimate (eq. lemma_B) against joint least squares
gain_weight: 0.0           # explicit override (beyond the paper): > 0 adds gain_weight * beta with K_1 Phi K_1' <= beta I; the default path bounds the spectrum instead (spectral_rule)
spectral_rule: auto        # auto | always | off: usable certificates, |lambda(F_1)| <= step_fraction / step where the paper's SDP gives faster modes (LMI region; status gain_excessive if infeasible)
step: null                 # s; null = max(sim.dt, sim.control_period), the step the closed loop runs at
step_fraction: 0.2         # nu: fastest data-based closed-loop mode |lambda| <= nu / step (explicit Euler needs < 2)
T_min: null                # null = z_i + m_i (Lemma 1: [Delta; U] of full row rank); Algorithm 1 starts at max(data.T, T_min)
kappa_fallback: true       # Theorem 3 fails at kappa (predicted from tune_samples subsystems before the design, or seen after it with every subsystem certified): design with kappa_i tuned from a search of alpha1(kappa); false keeps kappa
