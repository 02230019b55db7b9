"""The numerical audit of the paper's formal claims.

This package is reserved by the project's layout; the audit is the subject of issue 4 and is not yet
implemented. Importing it gives nothing beyond this docstring.
"""
