"""nscdf.learn"""
