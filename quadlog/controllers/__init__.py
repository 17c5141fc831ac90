"""The paper's controller stack, one module per law (each cites its equation numbers):

- observer.py       EEQ observer (13), M_b (20) and the ERRATA's tighter bound
- pbvs.py           tracking error (21), saturated PBVS law (23), thrust (24)
- cbf_qp.py         barrier (40), CBF-QP (43): closed form and OSQP
- apf.py            artificial-potential-field baseline (Simulation C)
- attitude_ref.py   desired attitude (25) with its guard, desired rates (26)-(27)
- differentiator.py Levant's second-order differentiator (28), ERRATA form
- attitude.py       geometric RISE attitude law (29)-(36)
- stack.py          ControllerStack: one step in the ERRATA order, explicit state

See docs/equations.md for the equation -> function map and every deviation from the print.
Pure computation: no I/O libraries are imported here.
"""

from quadlog.controllers.stack import ROW_KEYS, ControllerStack, StackState, StepOutput

__all__ = ["ControllerStack", "StackState", "StepOutput", "ROW_KEYS"]
