"""Controller design by loop shaping: sampled-loop margins, margin tables, convex-concave PID design."""
