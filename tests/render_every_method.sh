#!/usr/bin/env bash
# Every bundled scene by every method (and the cone sampler, and path in float64), small, through the
# command line, into OUT: run it with two installations and `cmp` the folders to show a change left
# the images byte-identical.
#     PATH=OLD/.venv/bin:$PATH tests/render_every_method.sh /tmp/old
#     PATH=NEW/.venv/bin:$PATH tests/render_every_method.sh /tmp/new
#     for f in /tmp/old/*.exr; do cmp "$f" "/tmp/new/$(basename "$f")"; done
set -u
out=$1
mkdir -p "$out"
for s in cornell_box cornell_spheres reflection refraction shadows whitted_1980; do
  for m in whitted distribution path radiosity; do
    gi-oracle render "$s" --method "$m" --width 48 --height 40 --spp 4 --seed 3 --no-progress \
      -o "$out/$s.$m.exr" > "$out/$s.$m.log" 2>&1; echo "$s $m rc=$?"
  done
  gi-oracle render "$s" --method whitted --sampler cone --width 48 --height 40 --no-progress \
    -o "$out/$s.cone.exr" > "$out/$s.cone.log" 2>&1; echo "$s cone rc=$?"
  gi-oracle render "$s" --method path --precision float64 --width 32 --height 24 --spp 2 --no-progress \
    -o "$out/$s.path64.exr" > "$out/$s.path64.log" 2>&1; echo "$s path64 rc=$?"
done
