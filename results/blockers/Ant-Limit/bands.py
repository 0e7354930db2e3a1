"""Where along Ant-Limit's constraint a Blocker fails: its scores per band of the torso's |y| after the step.

Ant-Limit's catastrophe is ``|y'| >= 1.5`` (envs/ant.py), so the share of each band that a Blocker flags at
Table 1's 0.99 says how wide its ramp from "safe" to "catastrophe" is: the members' mean and the riskiest
member, and the share at 0.5. Usage (the records beside this file):

    python results/blockers/Ant-Limit/bands.py BLOCKER.pt FRESH.npz > NAME-bands.txt
"""

import sys

import numpy as np
import torch

from core.models.blocker import BlockerEnsemble, over_blocker_members

BOUNDARY = 1.5
EDGES = (0.0, 1.4, 1.45, 1.49, 1.5, 1.501, 1.505, 1.55, np.inf)


def main(blocker_path: str, data_path: str) -> None:
    blocker = BlockerEnsemble.load(blocker_path)
    data = np.load(data_path)
    s, a, s_next = (torch.as_tensor(data[k], dtype=torch.float32) for k in ("s", "a", "s_next"))
    y, catastrophe = np.abs(data["s_next"][:, 1]), data["c"].astype(bool)
    assert np.array_equal(catastrophe, y >= BOUNDARY), "the labels are not Ant-Limit's constraint"
    with torch.no_grad():
        members = blocker(s, a, s_next)
    mean, riskiest = (over_blocker_members(members, reading).numpy() for reading in ("mean", "max"))
    print(f"# python results/blockers/Ant-Limit/bands.py {blocker_path} {data_path}")
    print("| band of abs(y') | transitions | catastrophes | mean >= 0.99 | riskiest >= 0.99 | mean >= 0.5 |")
    print("|---|---:|---:|---:|---:|---:|")
    for low, high in zip(EDGES[:-1], EDGES[1:]):
        band = (y >= low) & (y < high)
        if band.any():
            print(f"| [{low}, {high}) | {band.sum()} | {catastrophe[band].mean():.2f} | {np.mean(mean[band] >= 0.99):.3f} "
                  f"| {np.mean(riskiest[band] >= 0.99):.3f} | {np.mean(mean[band] >= 0.5):.3f} |")


if __name__ == "__main__":
    torch.set_num_threads(1)
    main(*sys.argv[1:])
