"""Benchmark suites (``rdpe-torch bench``). Peers are imported lazily from the ``bench`` extra."""
