# Double gyre (paper eqs. 6-8); defaults of Shadden et al. (2005)
defaults:
  - double_gyre_schema

name: double_gyre
A: 0.1
eps: 0.25
omega: 0.6283185307179586  # 2 pi / 10
