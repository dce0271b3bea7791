# A-posteriori checks of the guarantees after the design (ddism_lab.checks -> metrics.json "guarantees").
clf: true                  # network CLF condition L V <= -kappa V on the data-based nominal loop, sampled per subsystem
clf_box: null              # |x_ij| <= clf_box; null = ism.region if > 0, else the largest ISM x0_box, else data.x0_amplitude
clf_samples: 64            # sampled states per subsystem (plus the 2^n corners), log-uniform scales 1e-6..1 of the box
equivalent: true           # Theorem 'Filippov': low-pass filtered u_ISM vs -gamma on a dedicated ISM run (sim enabled)
equivalent_horizon: 1.0    # s (at most the first ISM scenario's horizon)
equivalent_cutoff_hz: null # zero-phase Butterworth cutoff; null = 1 / (100 control periods)
equivalent_order: 4
equivalent_skip: null      # s left out at both ends (filter edges); null = 5 / cutoff
