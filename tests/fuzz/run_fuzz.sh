#!/usr/bin/env bash
# Builds the libFuzzer targets with clang + ASan/UBSan in build-fuzz/ and runs each for RUNS
# inputs (default 3000) from a seed corpus of real file prefixes and small generated files.
# Exit status non-zero on any finding. Used by ctest (fuzz.parsers).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
runs="${RUNS:-3000}"
bdir="$root/build-fuzz"
CC=clang CXX=clang++ cmake -S "$root" -B "$bdir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DEVN_BUILD_FUZZ=ON -DEVN_SANITIZE="address,undefined" -DEVN_BUILD_TESTS=OFF -DEVN_BUILD_BENCH=OFF \
  -DEVN_BUILD_TOOLS=OFF >/dev/null
cmake --build "$bdir" --target fuzz_evt2 fuzz_evt3 fuzz_dat fuzz_aedat4 fuzz_aedat2 fuzz_npz fuzz_npy fuzz_safetensors fuzz_pth fuzz_camchain >/dev/null
shared="$root/../shared/data/events"
corpus="$bdir/corpus"
rm -rf "$corpus"
mkdir -p "$corpus"/{evt2,evt3,dat,aedat4,aedat2,npz,npy,safetensors,pth,camchain}
body() {  # the bytes after a '%' header, first N bytes
  python3 - "$1" "$2" <<'PY'
import sys
d = open(sys.argv[1], 'rb').read()
i = 0
while i < len(d) and d[i:i+1] == b'%':
    i = d.index(b'\n', i) + 1
sys.stdout.buffer.write(d[i:i + int(sys.argv[2])])
PY
}
if [ -d "$shared" ]; then
  body "$shared/evt2_sample.raw" 2048 > "$corpus/evt2/real"
  body "$shared/evt3_sample.raw" 2048 > "$corpus/evt3/real"
  body "$shared/ncars_sample.dat" 1024 > "$corpus/dat/real"
  head -c 4096 "$shared/aedat4_sample.aedat4" | tail -c +15 > "$corpus/aedat4/real"
  head -c 2048 "$shared/evt3_sample_reference.npy" > "$corpus/npy/real"
fi
printf '\x01\x00\x00\x80\x05\x48\x00\x10' > "$corpus/evt2/tiny"
printf '\x00\x40\xa8\x00\x00\x00\x03\xe8\x80\x00\x00\x05\x00\x00\x03\xe9' > "$corpus/aedat2/tiny"
printf '\x01\x80\x05\x60\x03\x00\x04\x28\x10\x30\xff\x4f' > "$corpus/evt3/tiny"
printf '\x00\x08\x10\x00\x00\x00\x05\x40\x00\x10' > "$corpus/dat/tiny"
printf '{"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}}' > /tmp/evn_st_hdr
python3 -c "import struct,sys; h=open('/tmp/evn_st_hdr','rb').read(); sys.stdout.buffer.write(struct.pack('<Q',len(h))+h+b'\0\0\x80?')" > "$corpus/safetensors/tiny"
python3 -c "import sys; h=b\"{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }\"; h=h+b' '*(64-10-len(h)-1)+b'\n'; sys.stdout.buffer.write(b'\x93NUMPY\x01\x00'+bytes([len(h),0])+h+b'\0'*8)" > "$corpus/npy/tiny"
python3 -c "import zipfile,sys; z=zipfile.ZipFile(sys.argv[2],'w'); z.writestr('events.npy', open(sys.argv[1],'rb').read()); z.close()" "$corpus/npy/tiny" "$corpus/npz/tiny"
# .pth seeds (zip and legacy) from python3-torch when it is there; a plain pickle otherwise.
/usr/bin/python3 - "$corpus/pth" <<'PY' 2>/dev/null || printf '\x80\x02}q\x00.' > "$corpus/pth/tiny"
import sys, torch
d = {"w": torch.arange(6.0).reshape(2, 3).t(), "h": torch.ones(2).half(), "n": torch.arange(2)}
torch.save(d, sys.argv[1] + "/zip.pth")
torch.save(d, sys.argv[1] + "/legacy.pth", _use_new_zipfile_serialization=False)
PY
cat > "$corpus/camchain/kalibr" <<'YAML'
cam0:
  camera_model: pinhole
  distortion_coeffs: [-0.048, 0.0113, -0.0554,
    0.0215]
  distortion_model: equidistant
  intrinsics: [22.6, 22.6, 17.3, 13.3]
  projection_matrix:
  - [19.9, 0.0, 17.7, 0.0]
  - [0.0, 19.9, 12.6, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  rectification_matrix:
  - [0.9998, 0.0150, -0.0044]
  - [-0.0149, 0.9998, 0.0050]
  - [0.0045, -0.0049, 0.9999]
  resolution: [34, 26]
YAML
printf '0.5 1 2 3\n4 5 6 7.25\n8 9 10 11\n' > "$corpus/camchain/map"
status=0
for fmt in evt2 evt3 dat aedat4 aedat2 npz npy safetensors pth camchain; do
  if ! "$bdir/tests/fuzz/fuzz_$fmt" -runs="$runs" -max_len=8192 -seed=1 -print_final_stats=0 -artifact_prefix="$bdir/" "$corpus/$fmt" \
       > "$bdir/fuzz_$fmt.log" 2>&1; then
    echo "fuzz_$fmt: FINDING (see $bdir/fuzz_$fmt.log)"; tail -30 "$bdir/fuzz_$fmt.log"; status=1
  else
    echo "fuzz_$fmt: $runs inputs, no findings"
  fi
done
exit $status
