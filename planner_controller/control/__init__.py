"""The continuous control, pure: vector fields, the kinematic model, the acceleration laws, the 200 Hz tick and one
vehicle's step. No sockets, threads, plotting or run-folder I/O; it imports nothing of planning/, flight/ or
studies/ (tests/test_layers.py).
"""
