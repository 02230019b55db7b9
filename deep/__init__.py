"""Deep learners (ARE-AC of Alg. 1 and its baselines).

This package is reserved by the project's layout; its algorithms are the subject of issue 5 and are not yet
implemented. Importing it gives nothing beyond this docstring.
"""
