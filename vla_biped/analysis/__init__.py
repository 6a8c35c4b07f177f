"""Analysis of recorded runs: the paper's evaluation and the stability of the walking cycle."""
