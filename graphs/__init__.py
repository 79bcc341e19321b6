"""How a job becomes a graph and is solved and judged."""
