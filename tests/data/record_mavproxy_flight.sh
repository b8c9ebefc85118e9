#!/usr/bin/env bash
# How tests/data/mavproxy_straight.tlog was recorded (then cut by cut_tlog.py --from-s 160 --to-s 230):
# a manual script, not a test (GCSPORT is a fixed UDP port).
# sim_vehicle (real time x SPEEDUP) <- MAVProxy (the ground station, logging its tlog) <- icsrl fly over UDP
set -u
OUT=${1:?usage: record_mavproxy_flight.sh OUT_DIR}; mkdir -p $OUT; SPEEDUP=${SPEEDUP:-5}; SEED=${SEED:-2}; METHOD=${METHOD:-straight}
cd "$(dirname "$0")/../.."; REPO=$PWD
.venv/bin/python -m sim_vehicle --tcp 127.0.0.1:0 --speedup $SPEEDUP --seed $SEED --epoch 1700000000 > $OUT/vehicle.out 2>&1 &
VPID=$!
for i in $(seq 100); do grep -q "listening on" $OUT/vehicle.out && break; sleep 0.2; done
PORT=$(grep -o "tcp:127.0.0.1:[0-9]*" $OUT/vehicle.out | head -1 | cut -d: -f3)
GCSPORT=${GCSPORT:-14561}
(cd $OUT && exec "$REPO/.venv/bin/mavproxy.py" --master tcp:127.0.0.1:$PORT --out udp:127.0.0.1:$GCSPORT --logfile $OUT/mavproxy.tlog --state-basedir $OUT --daemon --non-interactive > $OUT/mavproxy.out 2>&1) &
MPID=$!
sleep 8
timeout 300 .venv/bin/icsrl fly --connect udpin:127.0.0.1:$GCSPORT --method $METHOD --seed $SEED --rate-hz 40 --log $OUT/fly --json $OUT/fly/summary.json > $OUT/fly.out 2>&1
echo "fly rc=$?" >> $OUT/fly.out
kill $MPID $VPID 2>/dev/null; pkill -P $MPID 2>/dev/null; true
