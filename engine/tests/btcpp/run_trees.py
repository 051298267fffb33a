#!/usr/bin/env python3
"""Run behaviour trees through BehaviorTree.CPP 4 itself (PyPI behaviortreepy)
and print what its scripted leaves did, tick by tick.

Input (stdin): a JSON list of trees, each
  {"xml": "<root BTCPP_format=\"4\">...</root>",
   "leaves": {"l0": [2, "failure"], ...},
   "max_ticks": 40}
where every <Leaf name="l0"/> runs for 2 ticks (counting its first) and then
returns failure, like the engine tests' `busy` skill.

Output (stdout): a JSON list with one trace per tree, a list of ticks
  {"status": "running"|"success"|"failure", "log": [["start", "l0"], ["tick", "l0"], ...]}
ticked with tick_exactly_once (one root tick per engine tick, no re-tick on
wake-up signals) until the root completes or max_ticks ticks have run.
"""
import json
import sys

import behaviortreepy as bt

STATUS = {bt.NodeStatus.RUNNING: "running", bt.NodeStatus.SUCCESS: "success", bt.NodeStatus.FAILURE: "failure"}


def main():
    trees = json.load(sys.stdin)
    log = []
    script = {}
    left = {}

    def on_running(node):
        name = node.name()
        log.append(["tick", name])
        left[name] -= 1
        if left[name] > 0:
            return bt.NodeStatus.RUNNING
        return bt.NodeStatus.SUCCESS if script[name][1] == "success" else bt.NodeStatus.FAILURE

    def on_start(node):
        name = node.name()
        log.append(["start", name])
        left[name] = script[name][0]
        return on_running(node)

    def on_halted(node):
        log.append(["halt", node.name()])

    factory = bt.BehaviorTreeFactory()
    factory.register_simple_stateful_action("Leaf", on_start, on_running, on_halted)
    traces = []
    for t in trees:
        script.clear()
        script.update(t["leaves"])
        left.clear()
        tree = factory.create_tree_from_text(t["xml"])
        trace = []
        for _ in range(t["max_ticks"]):
            log.clear()
            status = STATUS[tree.tick_exactly_once()]
            trace.append({"status": status, "log": list(log)})
            if status != "running":
                break
        tree.halt_tree()  # so that halts of a tree still running are not logged in the next one
        traces.append(trace)
    json.dump(traces, sys.stdout)


if __name__ == "__main__":
    main()
