#!/usr/bin/env bash
# Per-tick cost of sonotree against BehaviorTree.CPP 4 (behaviortreepy) and
# py_trees 2.6 on the same tree shape, same machine, same run.
# Needs: pip install behaviortreepy py-trees   (the peers' harness is in
# ../shared/bench-peers/bt_tick_peers.py). Prints a markdown table.
set -euo pipefail
cd "$(dirname "$0")/.."
peers=${PEERS:-../shared/bench-peers/bt_tick_peers.py}
cargo bench -p sonotree-engine --bench tick -- --warm-up-time 2 --measurement-time 5 'tick/peer_shape' 2>/dev/null \
  | tee /tmp/sonotree_tick.txt >/dev/null
# criterion prints e.g. "tick/peer_shape/1081  time:   [7.9 µs 8.0 µs 8.1 µs]"
sonotree_us() {
  awk -v n="$1" '$1 == "tick/peer_shape/" n { v = $5; u = $6 } END {
    if (u == "ns") v /= 1000; else if (u == "ms") v *= 1000; printf "%.3f", v }' /tmp/sonotree_tick.txt
}
echo "| nodes (sonotree / peers' count) | sonotree | BehaviorTree.CPP 4 | py_trees 2.6 | BT.CPP / sonotree |"
echo "|---|---|---|---|---|"
for n in 10 100 1000; do
  groups=$(( n / 11 )); [ "$groups" -lt 1 ] && groups=1
  nodes=$(( 1 + 12 * groups ))
  out=$(python3 "$peers" "$n")
  bt=$(echo "$out" | awk '/BehaviorTree/ { for (i = 1; i <= NF; i++) if ($(i+1) == "us") print $i }')
  py=$(echo "$out" | awk '/py_trees/ { for (i = 1; i <= NF; i++) if ($(i+1) == "us") print $i }')
  peer_nodes=$(echo "$out" | awk '/BehaviorTree/ { for (i = 1; i <= NF; i++) if ($(i+1) == "nodes,") print $i }')
  st=$(sonotree_us "$nodes")
  ratio=$(python3 -c "print(f'{$bt / $st:.1f}x')")
  echo "| $nodes / $peer_nodes | ${st} us | ${bt} us | ${py} us | $ratio |"
done
