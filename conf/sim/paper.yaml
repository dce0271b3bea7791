# The paper's figure scenarios (Section V, Figs. 3-6) for whichever network is designed:
# Fig. 3: u* only from [-1, 1]; Figs. 4-5: u* + u_ISM from [-5e5, 5e5]; Fig. 6 (line network):
# u* + u_ISM from [-5000, 5000]. Figures go to <run>/figures.
defaults:
  - default
  - _self_

horizon: 10.0
scenarios:
  - name: fig3_iss_only
    controller: iss_only
    x0_box: 1.0
    horizon: 5.0
  - name: fig4_ism
    controller: ism
    x0_box: 5.0e+5
    horizon: 10.0
  - name: fig6_ism
    controller: ism
    x0_box: 5000.0
    horizon: 10.0
