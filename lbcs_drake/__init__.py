"""lbcs-drake: the Lyapunov-based Control Scheme for a 3D mobile manipulator, in Drake."""

__version__ = "0.1.0"
