"""nscdf.report"""
