"""nscdf.collision"""
