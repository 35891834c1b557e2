"""The site report: one self-contained HTML page per site (``report/report.html``).

:func:`report_stage` gathers every result of a site (all optional) into a page that opens
offline: inline CSS/JS, inlined SVG figures, base64 PNG and point data, an interactive 3D
view, and a provenance check of every output.
"""

from jointmap.report.stage import orientation_string, provenance_table, report_stage

__all__ = ["orientation_string", "provenance_table", "report_stage"]
