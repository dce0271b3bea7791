kind: polynomial
degree: 3
