"""`python -m pipeline.sweep --param samples=1,3,5`: the sweep under its published command name.
It runs the stage module `pipeline.stages.sweep` as the main program (an alias, no code)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("pipeline.stages.sweep", run_name="__main__", alter_sys=True)
