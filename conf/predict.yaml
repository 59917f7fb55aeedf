# python predict.py ckpt_path=RUN/checkpoints/last.ckpt input=IMAGE_OR_DIR_OR_BOP_ROOT [camera=K.json]
# The model is rebuilt from RUN/.hydra/config.yaml; nothing else has to match the training command.
defaults:
  - _self_
  - paths: default
  - hydra: default
  - runtime: default       # process settings: the C allocator (conf/runtime/default.yaml)

task_name: predict
ckpt_path: ???           # a train.py run's checkpoint of an image model (model=dgecn)
input: ???               # an image, a folder of images, or a BOP root (then split/ is read)
camera: null             # JSON with fx, fy, cx, cy (BOP camera.json) or K: required unless input is a BOP root
split: test              # the split of a BOP root
out: null                # output folder (default: the Hydra run directory outputs/predict/runs/...)
