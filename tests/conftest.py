import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("PRECONDRL_RAW_RATE_STEPS", "300")  # training runs measure the raw env briefly (subprocesses too)
