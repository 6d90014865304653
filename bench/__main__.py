"""Run every benchmark in turn."""

from bench import fmu_step

if __name__ == "__main__":
    fmu_step.main()
