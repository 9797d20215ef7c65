#!/bin/sh
# Regenerate the benchmark results of DESIGN §9 (README "What accuracy costs"):
#   results/peers.csv, results/peers.json                                 (bayesbrdf bench peers)
#   results/accuracy_vs_time.csv, .png, .json                        (bayesbrdf bench accuracy)
#
# Long: with SEEDS=1 about 2.5 h on the 2 shared cores it was run on (load average 7-11); the
# full SEEDS=3 roughly three times the accuracy part. Run it in the background from the
# repository root:
#
#   SEEDS=1 nohup scripts/make_bench_results.sh > results/bench_results.log 2>&1 &
#
# Each command writes its files atomically; the accuracy CSV is rewritten after every setting,
# so a long run shows its progress. The command line, data, budget and machine are in the
# CSV '#' headers. Needs the 'bench' extra (lmfit).
set -e
cd "$(dirname "$0")/.."
BAYESBRDF=${BAYESBRDF:-.venv/bin/bayesbrdf}
SEEDS=${SEEDS:-3}
"$BAYESBRDF" bench peers --out results
"$BAYESBRDF" bench accuracy --out results --seeds "$SEEDS"
