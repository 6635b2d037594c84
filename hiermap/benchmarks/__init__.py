"""Benchmarks of the method core (`hiermap bench core`) and the seeded synthetic data they and tests use."""
