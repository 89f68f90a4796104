"""Runs the authors' `dr_rrtstar.main()` as shipped, except that its final tree plot (a window, a
one-second pause and a PNG, after its own timer has stopped) is replaced by one line that counts
the nodes and those whose mean ends in the goal area: `scripts/bench-authors` reads that line and
their `Elapsed Total Time`."""
import os
import sys

sys.path.insert(0, os.getcwd())
import dr_rrtstar as planner  # noqa: E402


def count_nodes(self, _last):
    gx0, gx1, gy0, gy1 = planner.GOALAREA
    nodes = self.nodeList
    goal = sum(1 for n in nodes if gx0 <= n.means[-1, 0, 0] <= gx1 and gy0 <= n.means[-1, 1, 0] <= gy1)
    print(f"authors: nodes={len(nodes)} goal_nodes={goal}")


planner.DR_RRTStar.DrawGraph = count_nodes
planner.plt.close("all")
planner.main()
