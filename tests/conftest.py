import os

os.environ.setdefault("MPLBACKEND", "Agg")
# Ray starts its workers at nice 15 (its default RAY_worker_niceness): beside the other pytest-xdist
# worker, or anything else busy on the machine, the Ray tests' workers and trials then get almost
# no CPU and take several times longer.  At 0 they share the cores fairly (the processes that
# the Ray tests start, `ray start --head` and `python -m train.sweep`, inherit this variable).
os.environ.setdefault("RAY_worker_niceness", "0")
