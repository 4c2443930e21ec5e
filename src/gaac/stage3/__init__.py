"""Stage 3 (paper Sec. III-C): the optimal policy trained on W_2."""
