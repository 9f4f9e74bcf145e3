"""The telemetry advisor's peak memory (issue 22 item 7; not a test): ident.online_advice.stream_advice
on a stream's trial file, read whole (as before) or through app.identification.telemetry.advice_window
(the last 30 min, at most 18000 rows, as the advisor reads it now).  One run per process (ru_maxrss):

    python -m bench.telemetry_advice_memory TRIAL.csv whole|window

TRIAL.csv: a trial log, e.g. ``python -m sim.cli zigzag 15 --duration-s 3600 --out /tmp/long.csv``.
"""
import resource
import sys
import time
from pathlib import Path
from sim.modelfile import default_model
from app.identification.telemetry import advice_window, ADVICE_WINDOW_S, ADVICE_MAX_ROWS
from ident.online_advice import stream_advice
p = Path(sys.argv[1]); whole = sys.argv[2] == "whole"
m = default_model()
free = ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"]
names = list(m.coefficient_names)
prior = {n: abs(m.theta[names.index(n)]) * 0.5 + 1e-9 for n in free}
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t = time.time()
data = p.read_bytes() if whole else advice_window(p, ADVICE_WINDOW_S, ADVICE_MAX_ROWS)
out = stream_advice(m, list(m.theta), free, prior, {}, data)
print(p.name, "whole" if whole else "window", out.get("samples"), "samples; peak RSS after imports %.0f MB, at the end %.0f MB; %.0f s" % (r0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, time.time() - t), out.get("error"))
