"""Running the protocol, storing results, tables, figures and the performance harness."""
