"""The seed's planar position IK (no MuJoCo): kinematics, iteration, recovery, manifold.

Depends on :mod:`diffik.validate`, :mod:`diffik.exceptions` and
:mod:`diffik.hqp.projector` only.
"""
