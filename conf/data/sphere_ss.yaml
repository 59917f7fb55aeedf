# The sphere benchmark with Single-Stage's wider test range, sigma = 0..30 px.
defaults:
  - sphere
test_sigmas: [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30]
