"""Stage 2 (paper Sec. III-B): W_1 -> W_2, by the PFM-guided GA or in a learned model."""
