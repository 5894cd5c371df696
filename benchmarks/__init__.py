"""The facemotion performance benchmark: ``python -m benchmarks.run [--quick]`` (see docs/performance.md)."""
