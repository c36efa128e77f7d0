"""What runs a sweep, whatever the experiment: sweep files, the experiment protocol and
plan, the one compiled program, checkpoints, results with provenance, several processes,
and what the commands share."""
