# DG-PnP with the paper's input and output choices: no robust centres (plain cluster means),
# allocentric 6D columns regressed from an identity start, SITE translation relative to the
# RoI, no refinement. The components and widths are pnp=dgpnp's.
defaults:
  - dgpnp
  - _self_
robust_init: none
rot6d: cols
rot_init: none
translation: site
refine: none
graph_points: null        # the graph over every hypothesis, as the paper
