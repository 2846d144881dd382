"""flowform's pure core: the paper's algorithms and the simulation steps, with no I/O.

Scenario (scenario.py), least-squares fits (fitting.py), obstacle models (obstacles/), the
panel method (panel.py), leader navigation (navigation.py), relative kinematics
(kinematics.py), the bearing-only UKF (estimator.py), formation control (control.py), the
robots' per-tick steps (agents.py), the world (world.py) and the run metrics (metrics.py).
Conventions are defined once, in conventions.py.  Nothing here imports the protocol, the
services, the viewer or the command line.
"""
