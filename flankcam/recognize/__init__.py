"""Stage 2: from a scanned cloud to a recognised ruled patch (paper §3 filtering, §4 recognition)."""
