#!/usr/bin/env bash
# The main job on the built-in default: a short but complete DP vs DP+trace experiment in the real LIBERO
# simulator, nothing downloaded (scripts/experiment.sh at its default size: two libero_goal tasks that
# move the same bowl to different goals, 10 demos each from init states 10-29, 800 training steps per
# arm, 5 evaluation episodes per task and arm on init states 0-4). Resumable: rerun to continue.
# Size knobs (environment): see scripts/experiment.sh. Expect low absolute success rates at this
# size (docs/RESULTS.md, "Main job").
set -euo pipefail
exec bash "$(dirname "$0")/experiment.sh" "$@"
