"""The project's benchmark and study scripts (speed, memory, and the studies behind ``docs/``).

Each runs from the repository root as ``python -m benchmarks.<name>`` (for
example ``python -m benchmarks.models --quick``), uses only the public API of
``mtfactors``, and writes its results into ``benchmarks/<name>/`` or its
section of a page in ``docs/`` (``benchmarks._report.write_section``).
"""
