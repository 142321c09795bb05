"""Stage 3: cutter positioning along the rules of a ruled patch, swept-envelope deviation."""
