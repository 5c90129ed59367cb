"""nscdf.systems"""
