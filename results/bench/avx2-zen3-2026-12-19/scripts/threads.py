"""Throwaway: one compiled cpu-preset MBHI stepper, ms a step (median of 6 rounds of 60), at the process's torch threads."""
import sys, tempfile, statistics, warnings
from pathlib import Path
warnings.filterwarnings("ignore")
import torch
torch.set_num_threads(int(sys.argv[1]))
from benchmarks.training import Stepper, random_blocker
folder = Path(tempfile.mkdtemp())
st = Stepper("mbhi", "cpu", random_blocker(folder / "b.pt", 64, 2), folder / "run", compile_update=True)
st.time_steps(5)
print(sys.argv[1], round(statistics.median(st.time_steps(60) * 1e3 for _ in range(6)), 2))
