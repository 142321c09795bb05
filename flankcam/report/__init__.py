"""The overcut report for process planners: JSON (every number), HTML (offline, images
embedded), PNG pictures (matplotlib, Agg).

::

    report = build_report(...)            # dict, deterministic (no date, no timings)
    pictures = render_pictures(result)    # {"deviation", "along_u", "view3d"}: PNG bytes
    html = render_html(report, pictures, date="2026-12-12")
"""

from flankcam.report.build import build_report
from flankcam.report.figures import render_pictures
from flankcam.report.html import render_html

__all__ = ["build_report", "render_html", "render_pictures"]
