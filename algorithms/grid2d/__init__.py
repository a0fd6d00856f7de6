"""The simple 2D example of thesis 5.2: a complete small instance of planning with learning.

A disk robot moves between the integer points of a grid by impulses x_{k+1} = x_k + B tau_k
(5.1) whose gains B = diag(b_x, b_y) it learns by least squares while it flies (5.5)-(5.9).
Before flying, a plan's parameter convergence (5.10)-(5.13), path-error variance (5.15) and
collision probability (5.16)-(5.19) are predicted, and Algorithm 10's expanding A* picks the
plan of least expected time to success T / (1 - Phit) (5.20), which may practice a motion
in the open before it is needed in a narrow place (5.21)-(5.26).

Modules: ``grid_map`` (the map as TOML data), ``prediction`` (a plan's predicted learning and
collision probability), ``search`` (Algorithm 10), ``flight`` (flying a plan with true gains
drawn from the prior: the Monte Carlo truth), ``practicing`` (the condition (5.26)).
"""
