"""The discrete planner, pure: the world, the mission and its automata (Spot, automata-lib), the product, the receding
horizon, the live-lock and fine-resolution supervisors, the planner's modes and the 10 Hz planner. No sockets,
threads, plotting or run-folder I/O; it imports nothing of control/, flight/ or studies/ (tests/test_layers.py).
"""
