"""Topological Bayes filter of the thesis §3.5 (filter), its motion models and loop hypotheses."""

from hiermap.bayes.filter import BayesConfig, TopologicalFilter

__all__ = ["BayesConfig", "TopologicalFilter"]
