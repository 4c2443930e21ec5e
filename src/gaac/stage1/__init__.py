"""Stage 1 (paper Sec. III-A): the collectors of D_o and the selection of D_1."""
