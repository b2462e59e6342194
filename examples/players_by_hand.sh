#!/usr/bin/env bash
# players_by_hand.sh: the paper example as four hand-started ROS 2 processes
# (no launcher): the recorder, player p1, player p2 and the plant, configured
# by config/paper_example.params.yaml (p1 at T^1 = 3 with the game file,
# p2 at T^2 = 8 taking the game from the latched /lqgame/game topic).
#
# ---------------------------------------------------------------------------
# By hand, in four terminals
# ---------------------------------------------------------------------------
# First lease a ROS domain nobody else uses, in a fifth terminal (or in the
# background with `&`):
#
#   lqgame domain              # prints a free id, e.g. 42, and holds it until Ctrl-C
#
# (no lqgame run takes that id while it is held). In EVERY other terminal,
# from the repository root (the params file's paths, e.g.
# game_file: config/paper_example.yaml, are relative to the working directory):
#
#   cd /path/to/lqgame_ros && source .venv/bin/activate
#   export ROS_DOMAIN_ID=<the id lqgame domain printed> ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
#   unset ROS_LOCALHOST_ONLY
#
# (the same id everywhere; LOCALHOST keeps the run on this machine). Then,
# one per terminal, in any order:
#
#   python -m lqgame_ros.runtime.recorder --ros-args --params-file config/paper_example.params.yaml \
#       -p output:=runs/by_hand                       # must not exist yet
#   python -m lqgame_ros.runtime.player --ros-args --params-file config/paper_example.params.yaml -p player:=p1
#   python -m lqgame_ros.runtime.player --ros-args --params-file config/paper_example.params.yaml -p player:=p2
#   python -m lqgame_ros.runtime.plant --ros-args --params-file config/paper_example.params.yaml
#
# The plant waits until both players and the recorder are matched, plays
# 60 stages in lockstep and publishes 'done'; the recorder then closes the
# bag and every node exits by itself. Override any parameter with
# `-p name:=value` after the params file (-p stages:=25, -p horizon:=inf, ...).
# Afterwards: `lqgame evaluate runs/by_hand`.
#
# ---------------------------------------------------------------------------
# Non-interactively: this script
# ---------------------------------------------------------------------------
#   examples/players_by_hand.sh OUT_DIR [STAGES]      (STAGES default 60)
#
# starts the same four processes in the background in the right environment,
# waits for the plant to exit, lets the others finish, evaluates OUT_DIR and
# stops whatever is left on exit, Ctrl-C or SIGTERM. It uses $ROS_DOMAIN_ID if
# set; otherwise it runs itself again under `lqgame domain --`, which leases a
# free id the way `lqgame run` does and holds it while the script runs (so it
# never shares a domain with an lqgame run started meanwhile), passes Ctrl-C
# and SIGTERM on to it and returns its exit code. Node logs go to
# OUT_DIR.logs/. PYTHON overrides the interpreter (default: .venv/bin/python).
set -euo pipefail

usage() { echo "usage: $0 OUT_DIR [STAGES]" >&2; exit 2; }
[[ $# -ge 1 && $# -le 2 ]] || usage
STAGES=${2:-60}
[[ $STAGES =~ ^[1-9][0-9]*$ ]] || usage

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
PY=${PYTHON:-$REPO/.venv/bin/python}
[[ -x $PY ]] || PY=python3

# --- one ROS domain, this host only: lease one unless the caller gave it -----------
if [[ -z ${ROS_DOMAIN_ID:-} ]]; then
    # sets ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, unsets ROS_LOCALHOST_ONLY
    exec "$PY" -m lqgame_ros.cli domain -- bash "$REPO/examples/players_by_hand.sh" "$@"
fi
export ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
unset ROS_LOCALHOST_ONLY                      # deprecated; it would override the range

# Absolute output path first (it may be relative to the caller's directory), then the repo root.
OUT=$(realpath -m -- "$1")
cd "$REPO"
PARAMS=config/paper_example.params.yaml
if [[ -e $OUT && -n $(ls -A "$OUT" 2>/dev/null) ]]; then
    echo "$0: $OUT exists and is not empty" >&2; exit 2
fi
LOGS=$OUT.logs
mkdir -p "$LOGS"

# --- the node processes' environment -----------------------------------------------
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
export ROS_LOG_DIR=$LOGS PYTHONUNBUFFERED=1 RCUTILS_COLORIZED_OUTPUT=0
export OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}   # several numpy processes on few cores

# --- cleanup: whatever is still running when we leave ------------------------------
declare -A PIDS=()
cleanup() {
    local code=$?
    trap - EXIT INT TERM
    local alive=()
    for name in "${!PIDS[@]}"; do
        kill -0 "${PIDS[$name]}" 2>/dev/null && alive+=("${PIDS[$name]}")
    done
    if ((${#alive[@]})); then
        echo "stopping ${alive[*]}" >&2
        kill -TERM "${alive[@]}" 2>/dev/null || true
        for _ in $(seq 50); do                # 5 s grace, then SIGKILL
            kill -0 "${alive[@]}" 2>/dev/null || break
            sleep 0.1
        done
        kill -KILL "${alive[@]}" 2>/dev/null || true
        wait 2>/dev/null || true
    fi
    exit "$code"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

start() {  # start NAME MODULE ARGS...: one background process, output to its log
    local name=$1 module=$2; shift 2
    "$PY" -m "lqgame_ros.runtime.$module" --ros-args --params-file "$PARAMS" "$@" \
        >"$LOGS/$name.log" 2>&1 </dev/null &
    PIDS[$name]=$!
    echo "started $name pid $! (domain $ROS_DOMAIN_ID)"
}

echo "paper example by hand: $STAGES stages, recording to $OUT, logs in $LOGS"
start recorder recorder -p "output:=$OUT"
start p1 player -p player:=p1
start p2 player -p player:=p2
start plant plant -p "stages:=$STAGES"

# --- wait for the plant, then for the others (they exit on its 'done') -------------
# (`wait` returns early on a trapped signal, so Ctrl-C still reaches cleanup)
plant_code=0
wait "${PIDS[plant]}" || plant_code=$?
echo "plant exited with code $plant_code"
failed=$plant_code
for name in recorder p1 p2; do
    code=0
    for _ in $(seq 150); do kill -0 "${PIDS[$name]}" 2>/dev/null || break; sleep 0.1; done
    wait "${PIDS[$name]}" || code=$?
    echo "$name exited with code $code"
    ((code == 0)) || failed=1
done
if ((failed)); then
    for name in plant recorder p1 p2; do echo "--- $LOGS/$name.log"; tail -n 5 "$LOGS/$name.log"; done >&2
    exit 1
fi

# --- the recording, evaluated from the bag alone ------------------------------------
"$PY" -m lqgame_ros.cli evaluate "$OUT"
