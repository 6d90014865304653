"""Run every benchmark in turn."""

from bench import fmu_step, route_run

if __name__ == "__main__":
    fmu_step.main()
    route_run.main()
