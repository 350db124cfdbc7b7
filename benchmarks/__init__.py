"""Benchmarks of vole-mvs: `python -m benchmarks.run --suite quick|standard|...` (see README.md)."""
