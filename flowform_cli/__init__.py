"""The ``flowform`` command line: runs, recordings, reports, figures, benchmarks."""
