"""Stage 2: from a scanned cloud to a recognised ruled patch.

Filtering (paper §3) in :mod:`.filtering`, recognition and reconstruction (§4) in the rest.
"""
