# CorrespondenceStage: the extractor trained on its own losses (l1 L_d + l2 L_s + l3 L_k, no
# L_p) and tested with a non-learned head:  python train.py model=corr_stage pnp=ransac_epnp
# Its checkpoint initialises model=dgecn (model.init_from.extractor=...) or a PnP stage on a
# frozen extractor (model=pnp_stage extractor=dgecn model.init_from.extractor=...).
defaults:
  - dgecn
  - _self_
lambdas:
  pose: 0.0
