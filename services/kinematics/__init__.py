"""Arm models: forward kinematics, Jacobians, analytic IK, iterative solvers. No transport.

Functions take numpy arrays or torch tensors and answer in the same kind (torch is imported only
when a tensor comes in), so the pinn service differentiates through the very code the other
services run in numpy.
"""
