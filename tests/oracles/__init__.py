"""Oracles: the simplest formulations that define what fast production code must compute.

Each is a plain loop over the items a compiled kernel handles together (one segment, one query
arc, one ellipse at a time), written for reading, not speed; the tests compare the kernels with
them. Nothing in the packages imports them.
"""
