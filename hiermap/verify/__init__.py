"""Geometric verification of the Bayes filter's claim by scan registration (not in the thesis).

`Verifier(VerifyConfig()).step(frame, label, belief) -> hiermap.types.Verification`, every frame in
seq order; see `hiermap.verify.verifier` for the algorithm and docs/method-impl.md for the decisions.
"""

from hiermap.verify.config import VerifyConfig
from hiermap.verify.verifier import Verifier

__all__ = ["Verifier", "VerifyConfig"]
