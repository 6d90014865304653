import sys

from planner_controller.cli import main

sys.exit(main())
