# Sourced by eval-lens.sh and eval-randomized.sh after retrace-bin.sh: sets `models`, the five place
# descriptors their tables compare, making the three that are not shipped into out/lens/ first:
#   the shipped place model (MobileNetV2-NetVLAD, pretrained) and the same network with random
#   weights; the paper's trained VGG16-NetVLAD (place-vgg16) and its random weights; ORB-VLAD, 64 words
#   learnt from the mined forest-small training runs (out/train/mined-fs, which
#   tools/setup/train-shipped-models.sh makes).
descriptors=out/lens
mkdir -p "$descriptors"
[ -f "$descriptors/random-place-160.safetensors" ] || "$random_model_bin" --network "netvlad-p0:mobilenetv2@160" --seed 1 --out "$descriptors/random-place-160.safetensors"
[ -f "$descriptors/random-vgg16.safetensors" ] || "$random_model_bin" --network "netvlad:vgg16-w1/8@112" --seed 1 --out "$descriptors/random-vgg16.safetensors"
if [ ! -f "$descriptors/orb-vlad.safetensors" ]; then
  [ -f out/train/mined-fs/manifest.json ] || { echo "run tools/setup/train-shipped-models.sh first (out/train/mined-fs)" >&2; exit 1; }
  "$bin" --log-level warn train baseline orb-vlad --data out/train/mined-fs --seed 1 --out "$descriptors/orb-vlad.safetensors"
fi
# shellcheck disable=SC2034  # used by the scripts that source this one
models=(models/shipped/place.safetensors "$descriptors/random-place-160.safetensors" models/shipped/place-vgg16.safetensors
        "$descriptors/random-vgg16.safetensors" "$descriptors/orb-vlad.safetensors")
