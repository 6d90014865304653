"""Run every benchmark in turn."""

from bench import (
    experiments,
    fmu_step,
    inproc_link,
    input_limits,
    link,
    planner,
    plant_roundtrip,
    random_worlds,
    realtime,
    recording,
    route_run,
    startup,
    sweep,
    trace_log,
    tune,
)

if __name__ == "__main__":
    fmu_step.main()
    plant_roundtrip.main()
    route_run.main()
    startup.main()
    recording.main()
    trace_log.main()
    planner.main()
    tune.main()
    input_limits.main()
    link.main()
    inproc_link.main()
    random_worlds.main([])
    random_worlds.main(["--family", "dead_end", "--worlds", str(random_worlds.DEAD_END_WORLDS)])
    sweep.main()
    experiments.main([])
    realtime.main([])
