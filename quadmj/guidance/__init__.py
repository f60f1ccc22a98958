"""Convex guidance: plans for the point-mass quadrotor model of the seed's section I.D."""
