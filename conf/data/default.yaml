# Two-trajectory collection (eqs. data_ct, PD). T samples every tau seconds.
T: 10
tau: 0.01
excitation: uniform        # uniform | prbs | multisine
amplitude: 100.0           # input amplitude (NUMERICS.md: [-100, 100] gives cond(Delta) ~ 2e5)
x0_amplitude: 3.0          # x0 uniform in [-a, a]^n, shared by both trajectories
internal_input: random     # zero | random: w_i injected during collection
internal_amplitude: 1.0
derivative: exact          # exact (noise-free, the paper) | forward | central | savgol | tv (Remark 2; tv_weight, tv_noise: null = from the data)
substeps: 2                # RK4 steps per sampling interval (h = 5 ms: local error ~1e-10; exact derivative samples are f at the sampled states, so the data are consistent whatever the step)
prbs_hold: 1
precision: auto            # auto | extended | float64: exact derivative samples in np.longdouble (auto: where wider than float64, noise-free exact data); needed from the paper's [-5e5, 5e5]
experiments: 1             # experiment pairs stacked into the T samples (each from its own x0); Algorithm 1 raises it when the zero-input data stay on an invariant set or the open loop escapes
