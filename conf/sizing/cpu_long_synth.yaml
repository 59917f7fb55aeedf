# @package _global_
# profile=cpu_long on the built-in synth data: 384 training scenes (3072 images; generated once,
# ~5 min) and 3 epochs of them (1152 steps, ~95 min on 2 AMD EPYC cores with Lite0), validated
# every 192 steps. Measured (README; docs/dgecn_synth_measurements.md): test ADD(-S)@0.1d 40.3 % on 341 instances
# (data.synth.test_scenes=10; 45.0 % on the default 100), against 24.7 % for the earlier cpu_long (128 scenes x 5 epochs =
# 640 steps, ~42 min: data.synth.scenes=128 trainer.max_epochs=5) and 18.4 % for python train.py.
# A second run of this profile scored 32.9 % (2026-12-21); its weights with the GT depth map and model.test_refine=depth 58.7 %.
# A third (2026-12-21, 70 min on that day's host) 40.4 %; its depth decoders refit for two epochs (experiment=depth_refit
# trainer.max_epochs=2 extractor.depth.object_weight=10, now its defaults) 44.9 %, and with model.test_refine=icp 49.6 %
# (a second refit: 53.5 %, a third 48.0 %). That depth term from the start instead (extractor.depth.loss=both
# extractor.depth.object_weight=10; 2026-12-22): 40.7 %, 40.5 % with ICP.
# A fourth (seed=3, 2026-12-23, 65 min) 32.3 %; its refit 41.7 %, with ICP 46.4 %: the refit fixes the depth, not the rotation.
# A fifth (seed=4, 2026-12-23) 30.0 % (rotation alone 56.8 %); its refit 30.0 / 35.6 % (the checkpoint val kept / the last), with ICP 33.8 / 41.3 %.
# A sixth (seed=5, extractor.roi_context=2, 2026-12-24) 35.8 % (rotation alone 75.8 %, the best; translation 42.4 %); refit + ICP 41.6 %.
# A seventh (seed=3 with extractor.roi_context=2, the fourth's pair) 37.3 % (rotation alone 66.3 %; 64.8 against 64.6 % on the GT RoIs:
# the sixth's rotation was its seed's); refit + ICP 41.2 %. An eighth at half the batch (data.batch_size=4, 2304 steps, 58 min)
# 34.1 %, the batch-8 runs' keypoints; refit + ICP 40.2 %. The recipe over nine refits of seven runs: mean 45.0 %.
# Distinct views beat repeats at equal steps (64 x 10 against 128 x 5: 11.7 against 19.6 %), but not past 384 scenes:
# 768 scenes for the same 1152 steps (data.synth.scenes=768 trainer.max_epochs=2 +trainer.max_steps=1152; 60.5 min
# on 2026-12-21's host) scored 35.9 / 40.0 % (the checkpoint val picked / the last).
data:
  synth:
    scenes: 384
extractor:
  roi_features: crop       # align (the 30-min default) scored 35.0 % here at 4 epochs (1536 steps, 82 min): its rotation falls behind
  conf_scale: 1.0          # every run above; 4 (the 30-min default's) scored 28.6 % here at seed 3
                           # against 32.3 % at 1 (rotation alone 59.0 against 63.0 %; 2026-12-24)
trainer:
  max_epochs: 3             # 4 (1536 steps, 78 min) scored 37.5 % on the same 341: more steps stop paying; the DRN depth limits
  val_check_interval: 0.5   # twice an epoch (a fraction, so other sizes keep working: 192 steps here)
