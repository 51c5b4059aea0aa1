"""fgloc.smoothing"""
