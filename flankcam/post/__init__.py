"""Stage 4: from a CL path to a machine program (kinematics, dialects, postprocessors/*.toml)."""
