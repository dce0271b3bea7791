# Any list of nonlinear terms (the linear block x1..xn is always first)
kind: custom
terms: ["x1**2", "x1*x2", "log(1 + x2**2)", "cos(x1*x2)"]
