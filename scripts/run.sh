#!/usr/bin/env bash
# The main job: bring the environment up, print the hexapod's range of motion (paper, Table 2), and check example
# motions for the paper's dry cylinder: the single-frequency surge test of Table 1 (accepted), a faster and larger
# one (refused, with what to change), a sequence of point-to-point moves, and the SISO multisine design; then the
# paper's verification campaign in simulation, end to end: the checked design played on the twin with the paper's
# 41.1 ms delay hidden in it, recorded as contract bags, identified: dry (the mass, 16.67 kg) and wet (mass plus
# capytaine's added mass). Last, the same dry campaign through the live node graph on fake hardware, the nodes in
# separate processes on loopback DDS (about 8 minutes: the two 202 s experiments run in real time), identified.
# Part E: the paper's debugging episode (a hidden delay and a damaged gauge) diagnosed and corrected, and the live
# campaign's bag diagnosed. Part F: a short experiment tracked by the camera tracker on the synthetic camera.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
bash scripts/bootstrap.sh
# shellcheck source=scripts/env.sh
source scripts/env.sh
OUT="${HEXAPOD_OUT:-$ROOT/out}"
mkdir -p "$OUT"
SETUP=config/setup_dry_cylinder.yaml

# Each recovered figure is checked against its truth and tolerance by scripts/verify.py, from the JSON (and NPZ) files
# the step wrote, never from printed text. A miss is named at once and the script goes on; it exits 1 at the end,
# naming every step that missed. Tolerances (today's figures in brackets):
#   dry simulation    mean 16.67 +- 0.10 kg, RMSE <= 0.10 kg [16.67, 0.034]; delay 41.1 +- 1 ms [41.07]
#   wet simulation    mean within 0.20 kg of capytaine's prediction, RMSE <= 0.15 kg [0.036]
#   episode           time_delay 41.1 ms +- 5 %, loadcell_load_coupling k_fx 0.00235 1/N +- 15 % [0.002349];
#                     corrected surge mass within 3 % of capytaine's [34.68 on 34.68; uncorrected 30.17 is -13 %]
#   live campaign     measured input (Part H): mean 16.67 +- 0.10 kg, RMSE <= 0.05 kg (the issue's goal; the offline
#                     figure is 0.035). Commanded input: mean 16.67 +- 0.50 kg, RMSE <= 1.0 kg: the fake controller's
#                     PID (40 Hz) is a lag, not a pure delay, and stays in the matrices (16.68 kg, RMSE 0.017 after
#                     Part G); +- 0.5 kg catches the 15.06 and 11.17 kg of the timing faults before Part G.
#   tracking          RMSE <= 1 mm and <= 0.1 deg, the paper's figures [0.85 mm, 0.015 deg]
#   live diagnosis    corrected surge mass within 3 % of 16.67 kg [16.68, 16.50]
MISSED=()
verify() {  # verify STEP CHECK ARGS...: scripts/verify.py; a miss is remembered, the run goes on
    local step="$1"
    shift
    python scripts/verify.py "$step" "$@" || MISSED+=("$step")
}

echo "== Range of motion of each DOF from home (paper, Table 2)"
hexapod-plan workspace

echo
echo "== Single-frequency surge, 1 Hz, 5 cm, 15 periods (paper, Table 1), about the cylinder's cg"
hexapod-plan sine --dof x --amplitude 0.05 --frequency 1 --periods 15 --out "$OUT/surge_1hz_50mm.csv" --setup "$SETUP" --quiet >/dev/null
hexapod-plan check "$OUT/surge_1hz_50mm.csv" --setup "$SETUP" --quiet

echo
echo "== Surge at 2 Hz and 10 cm: refused (exit 1), with the amplitude scale that would pass"
set +e
hexapod-plan sine --dof x --amplitude 0.10 --frequency 2 --periods 15 --out "$OUT/surge_2hz_100mm.csv" --setup "$SETUP" --quiet
status=$?
set -e
[ "$status" -eq 1 ] || { echo "expected a refusal (exit 1), got exit $status" >&2; exit 1; }

echo
echo "== Point-to-point moves through examples/moves.yaml (minimum jerk, as fast as the limits allow)"
hexapod-plan move examples/moves.yaml --out "$OUT/moves.csv" --setup "$SETUP" --quiet

echo
echo "== The paper's dry SISO multisine surge campaign (Table 1): design, crest factors, safety check, plots"
hexapod-multisine design config/multisine_siso_surge.yaml --out "$OUT/siso_surge" --setup "$SETUP" --quiet

echo
echo "== Verification in simulation, dry SISO surge (Table 1): simulate and record the bag, identify it"
rm -rf "$OUT/siso_dry" "$OUT/siso_wet"
hexapod-sysid simulate "$OUT/siso_surge/design.json" --setup "$SETUP" --out "$OUT/siso_dry" --delay 0.0411 --seed 1 --quiet
hexapod-sysid identify "$OUT/siso_dry" --out "$OUT/siso_dry_id"
echo "   truth: 16.67 kg (the sprung mass), delay 41.1 ms (hidden in the simulation)"
verify "dry simulation" mass "$OUT/siso_dry_id/identification.json" --truth 16.67 --tol 0.10 --rmse 0.10
verify "dry simulation" delay "$OUT/siso_dry_id/identification.json" --truth 0.0411 --tol 0.001

echo
echo "== Verification in simulation, wet SISO surge: cylinder top 17.5 cm below the surface (capytaine prediction)"
hexapod-sysid simulate "$OUT/siso_surge/design.json" --setup config/setup_wet_cylinder.yaml --out "$OUT/siso_wet" --delay 0.0411 --seed 2 --quiet
hexapod-sysid identify "$OUT/siso_wet" --out "$OUT/siso_wet_id" --delay-from "$OUT/siso_dry_id/identification.json"
echo "   truth: 16.67 kg plus the added mass capytaine predicts (the twin's hydrodynamics); plots in $OUT/siso_*_id/"
verify "wet simulation" mass "$OUT/siso_wet_id/identification.json" --prediction --tol 0.20 --rmse 0.15

echo
echo "== The paper's episode (Part E): a wet surge-and-heave load test recorded with a 41.1 ms delay and a damaged"
echo "   gauge whose fx/fy sensitivity follows the axial load (fx reads 87 % under the buoyant cylinder's -55 N);"
echo "   the diagnosis is told neither, names both, and the corrected identification lands on capytaine's added mass"
hexapod-multisine design config/multisine_load_test.yaml --out "$OUT/load_test" --setup config/setup_wet_cylinder.yaml --quiet >/dev/null
cat > "$OUT/episode_hidden.yaml" <<'YAML'
# the truth hidden in the simulated episode (only hexapod-sysid simulate reads it)
kind: hexapod_ros model extension
effects:
  time_delay: {delay_s: 0.0411}
  loadcell_load_coupling: {coefficients: {fx: 0.00235, fy: 0.00235}}
YAML
rm -rf "$OUT/episode" "$OUT/episode_diag" "$OUT/episode_id"
hexapod-sysid simulate "$OUT/load_test/design.json" --setup config/setup_wet_cylinder.yaml --out "$OUT/episode" --model "$OUT/episode_hidden.yaml" --seed 3 --quiet
hexapod-sysid diagnose "$OUT/episode" --out "$OUT/episode_diag" --quiet
hexapod-sysid identify "$OUT/episode" --out "$OUT/episode_id" --model "$OUT/episode_diag/model.yaml" --quiet
echo "   report: $OUT/episode_diag/report.md (residual spectra and line ratios as PNG beside it)"
verify "episode diagnosis" finding "$OUT/episode_diag/diagnosis.json" --effect time_delay --param delay_s --truth 0.0411 --rel-tol 0.05
verify "episode diagnosis" finding "$OUT/episode_diag/diagnosis.json" --effect loadcell_load_coupling --param coefficients.fx --truth 0.00235 --rel-tol 0.15
verify "episode diagnosis" corrected "$OUT/episode_diag/diagnosis.json" --rel-tol 0.03

echo
echo "== The dry SISO campaign through the live graph on fake hardware (7 minutes in real time): planner, Galil bridge"
echo "   on a fake DMC-4080 (41.1 ms from trigger to motion), DAQ on a fake NI 9239 fed by the twin, load cell, recorder"
rm -rf "$OUT/siso_live" "$OUT/siso_live_id"
hexapod-run "$OUT/siso_surge/design.json" --bag "$OUT/siso_live" --fake --identify "$OUT/siso_live_id"
echo "   truth: 16.67 kg, from the measured motion (the Galil data record; the wrench aligned by the trigger edge"
echo "   the NI 9402 counter located in the DAQ's sample clock)"
verify "live campaign" mass "$OUT/siso_live_id/identification.json" --truth 16.67 --tol 0.10 --rmse 0.05 --input measured
echo "   and from the commanded motion: the fake controller's 41.1 ms plus its PID's lag stay in it"
rm -rf "$OUT/siso_live_cmd_id"
hexapod-sysid identify "$OUT/siso_live" --out "$OUT/siso_live_cmd_id" --input commanded --quiet
verify "live campaign (commanded input)" mass "$OUT/siso_live_cmd_id/identification.json" --truth 16.67 --tol 0.50 --rmse 1.0 --input commanded

echo
echo "== Camera tracking beside a campaign (Part F): a short surge experiment through the graph, the camera tracker on"
echo "   the synthetic camera (ChArUco board, eye-to-hand calibrated), tracked against commanded"
hexapod-multisine design config/multisine_siso_surge.yaml --out "$OUT/short_surge" --resolution 0.2 --periods 3 --setup "$SETUP" --no-clearance --quiet >/dev/null
rm -rf "$OUT/tracked" "$OUT/tracked.tracking"
hexapod-run "$OUT/short_surge/design.json" --bag "$OUT/tracked" --fake --track --experiments 0 --quiet
# the fake platform follows its command 41.1 ms late (--fake-delay): the raw RMSE against the command is that lag
# times the speed at the frames the tracker had CPU for; the lag and what is left once it is out are the checks
verify "camera tracking" tracking "$OUT/tracked.tracking/tracking.json" --lag-ms 41.1 --lag-tol 3 \
    --max-mm-after-lag 0.2 --max-deg 0.1

echo
echo "== What the simulation gets wrong about the live campaign (Part E): the fake controller's delay and servo"
rm -rf "$OUT/siso_live_diag"
hexapod-sysid diagnose "$OUT/siso_live" --out "$OUT/siso_live_diag" --quiet
verify "live diagnosis" corrected "$OUT/siso_live_diag/diagnosis.json" --rel-tol 0.03

echo
if [ "${#MISSED[@]}" -gt 0 ]; then
    printf 'run.sh: FAILED: verification missed in: %s\n' "$(printf '%s; ' "${MISSED[@]}" | sed 's/; $//')" >&2
    exit 1
fi
echo "run.sh: every verification within its tolerance"
