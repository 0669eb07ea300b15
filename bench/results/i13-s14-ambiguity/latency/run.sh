#!/bin/bash
# paired latency bd81f6b (OLD) vs HEAD (NEW), engine in process, runs alternated per set
source /work/main/.venv/bin/activate
cd /work/main
OLD="env PYTHONPATH=/tmp/s14/bd81-site python -m cloudvision.cli.main"; NEW="cloudvision"
R=${1:-/tmp/s14/lat}
one() { # which rep
  local V=$1 tag=$2 rep=$3
  local D=$R/$tag-$rep; mkdir -p $D
  uptime > $D/load-start.txt
  $V eval --map /tmp/s13/tum-default/maps/tum-full_opencv-f2e73b0e/lidar --queries /tmp/s14/tum-robot --rows ours --out $D/tum > $D/tum.log 2>&1
  $V eval --7scenes ../shared/data/7scenes-redkitchen-50 --rows ours --maps-dir /tmp/s13/7s-maps --out $D/7s > $D/7s.log 2>&1
  $V eval --map /tmp/s13/small-maps/lidar --queries /tmp/s13/small/robot --rows ours --out $D/small > $D/small.log 2>&1
  $V eval --map /tmp/s13/eval-off/maps/lidar --queries /tmp/s13/office-off/robot --rows ours --out $D/office-off > $D/office-off.log 2>&1
  $V eval --map /tmp/s13/office-maps/lidar --queries /tmp/s13/office/robot --rows ours --max-queries 60 --out $D/office > $D/office.log 2>&1
  uptime > $D/load-end.txt
}
one "$OLD" OLD 1; one "$NEW" NEW 1; one "$NEW" NEW 2; one "$OLD" OLD 2
echo done > $R/DONE
