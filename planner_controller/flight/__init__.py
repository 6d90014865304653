"""Flying one run: the clock drivers (lockstep, realtime), the plant link (UDP or in process), the realtime planner
thread, the run folder, metrics, figures, the Rerun recording, replay and export. It drives planning/ and control/
and is driven by studies/, the API and the command line.
"""
