# The paper's 9-term extended dictionary: [x1, x2, x1^2, x1 x2, x2^2, sin(x1 x2), cos(x1 x2),
# ln(1+x1^2), ln(1+x2^2)]
kind: paper_extended
