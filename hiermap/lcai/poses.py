"""Former home of the SE(2) pose algebra, now `hiermap.se2` (kept while hiermap/verify moves over)."""

from hiermap.se2 import *  # noqa: F403
