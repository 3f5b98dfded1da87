"""The planner: prompts, planning backends, replanning and the build loop."""
