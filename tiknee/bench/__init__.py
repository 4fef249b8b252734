"""What the benchmark scripts (``scenarios/bench_*.py``) share: the run's code version and other
processes' load (:mod:`.env`), and the element-kernel cases and their timer (:mod:`.elements`)."""
