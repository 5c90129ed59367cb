"""nscdf.plan"""
