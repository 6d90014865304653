"""Run every benchmark in turn (`make bench`); `python -m bench.<name>` runs one, with its own options."""

import sys

from bench import (
    asr_bound,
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
    if sys.argv[1:] in (["-h"], ["--help"]):  # say what runs, run nothing
        print(__doc__.strip())
        print("benchmarks, in order: fmu_step plant_roundtrip route_run startup recording trace_log planner tune "
              "input_limits link inproc_link asr_bound random_worlds sweep experiments realtime")
        sys.exit(0)
    if sys.argv[1:]:
        print(f"python -m bench: expected no argument (or --help), found {' '.join(sys.argv[1:])!r}", file=sys.stderr)
        sys.exit(2)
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
    asr_bound.main()
    random_worlds.main([])
    random_worlds.main(["--family", "dead_end", "--worlds", str(random_worlds.DEAD_END_WORLDS)])
    sweep.main()
    experiments.main([])
    realtime.main([])
