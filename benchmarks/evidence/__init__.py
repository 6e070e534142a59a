"""The evidence suite's sections, one module per section of ``benchmarks/RESULTS.md``.

Each section module has ``run(suite) -> dict`` (its JSON part) and ``render(part, meta) ->
list[str]`` (its Markdown lines); ``harness`` holds what they share and ``report`` puts the
parts together. The command is ``benchmarks/suite.py``.
"""

from evidence import (
                      ablation,
                      bunny,
                      failures,
                      iterations,
                      keypoints,
                      main_table,
                      refinement,
                      robustness,
                      runtime,
)

SECTIONS = {"main": main_table, "keypoints": keypoints, "iterations": iterations, "runtime": runtime,
            "ablation": ablation, "robustness": robustness, "refinement": refinement, "bunny": bunny,
            "failures": failures}
"""Section name (``--sections``, the JSON file's name) -> its module, in the report's order."""
