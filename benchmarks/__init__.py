"""The benchmark scripts (run each as ``python benchmarks/<name>.py``); a package so that
the tests can import the model and the goals of ``dual_iiwa.py``."""
