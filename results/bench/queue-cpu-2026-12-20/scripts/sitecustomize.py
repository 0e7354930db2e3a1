import os, sys
v = os.environ.get("SWITCH_US")
if v:
    sys.setswitchinterval(float(v) * 1e-6)
