"""nscdf.bench"""
