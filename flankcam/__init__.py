"""flankcam — 5-axis flank (swarf) milling of ruled surfaces recognised in scanned point clouds.

Units are millimetres (and mm/min) everywhere; angles are radians inside, degrees only in
program text and reports.
"""

__version__ = "0.1.0"
