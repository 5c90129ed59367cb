"""nscdf.scdf"""
