"""Loop Closing with Appearance Information, LCAI (thesis Chapter 4).

Register the submap chain to a georeferenced top-view image: energy E = E_ext + ε·E_M + C, a genetic
algorithm for a rough global fit, then a gradient-vector-flow snake. Entry point:
`hiermap.lcai.optimize.optimize(config, clouds, image, cfg)`; configuration from odometry and labels:
`hiermap.lcai.configuration.build_configuration`. Peers for evaluation live in `hiermap.lcai.peers`.
"""
