"""JSON output shared by every command: plain JSON types, no NaN, atomic writes.

Every result file the project writes (simulate, tune, match, diagnose, demo, report
inputs) goes through the one writer, :func:`twin.outputs.write_json_atomic` (one file)
or :class:`twin.outputs.OutputPlan` (several outputs, all or nothing); a value that
cannot be computed (inf, NaN) is written as ``null``. This module keeps the old import
path.
"""

from __future__ import annotations

from twin.outputs import check_output_folder, clean_json, write_json_atomic

__all__ = ["clean_json", "check_output_folder", "write_json_atomic"]
