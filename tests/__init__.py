"""The tests; `tests.support` holds the tooling they share with the benchmarks."""
