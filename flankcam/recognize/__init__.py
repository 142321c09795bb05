"""Stage 2: from a (filtered) cloud to a recognised ruled patch — recognition and
reconstruction, paper §4. The filter (§3), the stage before, is :mod:`flankcam.filter`.
"""
