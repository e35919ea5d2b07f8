"""Pure control math for the Lyapunov-constrained NMPC of Wang, Pan, Hu & Zhao.

No I/O, no MAVLink, no processes: everything here is a function of numbers.
Frame: the "paper" frame, world ENU (x east, y north, z up, yaw CCW from +x),
body axes FLU rotated by yaw only. See ``controller.frames`` for MAVLink NED/FRD.
"""
