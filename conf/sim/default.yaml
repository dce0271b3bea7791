# Closed-loop simulation of the designed network (Section V). `sim=none` or sim.enabled=false
# turns it off; `sim=paper` runs the paper's figure scenarios (Figs. 3-6).
enabled: true
engine: numba              # numba (fused compiled kernel) | numpy (plain reference, slow)
integrator: euler          # euler | rk4: the plant, at the fixed step dt
dt: 1.0e-4                 # s
control_period: null       # s; null = dt. Zero-order hold; an integer multiple of dt
horizon: 3.0               # s, default of the scenarios below
x0_box: 1.0                # initial states uniform in [-a, a] (or [lo, hi]), per subsystem
boundary_layer: ${ism.boundary_layer}  # 0 = the paper's discontinuous law; > 0 is beyond it
representatives: 10        # subsystems streamed to recorders/figures (count or index list)
decimate: 10               # stream every 10th step (1 ms)
block_steps: 2000          # steps per streamed chunk (memory bound; results independent of it)
n_jobs: 2                  # scenarios in parallel (processes)
threads: 1                 # numba threads per scenario (>1: parallel kernel; keep n_jobs*threads <= cores)
converge_tol: 0.05         # converged: max |x_ij(T)| <= this (ISM band ~4e-3, ISS-only ~0.2)
clf_floor_factor: 2.0      # safety factor of the CLF floor (see ddism_lab.simulate)
divergence_threshold: 1.0e+100
figures: true              # write <run>/figures/*.png|pdf when the run has an output dir
progress: true             # a bar per scenario in simulated seconds (plain lines when stderr is no terminal)
figure_formats: [png, pdf]
perturbation:
  kind: plant              # plant (the plant's gamma: 20 sin(100 t)) | sine | random | step | none
  amplitude: null          # null = plant.gamma_bound
  frequency: 100.0         # rad/s (sine)
  phase_spread: 0.0        # rad (sine): per-subsystem phases uniform in [0, phase_spread)
  hold: 0.01               # s (random): hold time, a multiple of dt
  time: 0.0                # s (step): switch-on time
  seed: 0
  allow_exceed: false      # amplitude > gamma_bound is an error unless true
# Fig. 3 (u* only, from [-1, 1]) and the ISM run from [-5000, 5000] (the paper's Fig. 6 box).
# The paper's Fig. 4 box [-5e5, 5e5] is in `sim=paper`: there x1^2 = 2.5e11 multiplies the
# rounding of the data, so the design must be screened for it (ism.region = 5e5, set by the
# paper experiments, with data.precision = auto/extended; README, "Known limits").
scenarios:
  - name: iss_only
    controller: iss_only
    x0_box: 1.0
    horizon: 3.0
  - name: ism
    controller: ism
    x0_box: 5000.0
    horizon: 8.0
