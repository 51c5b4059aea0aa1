"""fgloc.ukf"""
