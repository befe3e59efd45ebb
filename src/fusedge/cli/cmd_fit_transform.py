"""`fusedge fit-transform`: fit a 2-D transform to point pairs from a CSV."""
