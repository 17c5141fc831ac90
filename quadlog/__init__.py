"""quadlog: offline replay and reports for vision-based safety-critical quadrotor landing.

The package implements the controller stack of "Vision-Based Safety-Critical Landing Control of
Quadrotors With External Uncertainties and Collision Avoidance" (EEQ observer, saturated PBVS law,
CBF-QP safety filter, geometric RISE attitude control, HOSM differentiator) once, and uses that one
implementation in the closed-loop simulator and in log replay.
"""

__version__ = "0.1.0"
