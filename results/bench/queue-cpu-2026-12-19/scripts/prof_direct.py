import sys, os, cProfile, pstats
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__))); sys.path.insert(0, os.getcwd())
import direct, tempfile
from benchmarks.server import seed_project, overseer_tokens
from server.db import Database
tmp = tempfile.mkdtemp()
db = Database(f"sqlite:///{tmp}/b.db"); db.upgrade()
pid = seed_project(db, 40, 300)
toks = overseer_tokens(db, [f"o{i}" for i in range(8)], "overseer")
direct.run(db, pid, toks[0], 20)
pr = cProfile.Profile(); pr.enable()
direct.run(db, pid, toks[1], 200)
pr.disable()
st = pstats.Stats(pr); st.sort_stats("cumulative").print_stats(45)
st.sort_stats("tottime").print_stats(25)
