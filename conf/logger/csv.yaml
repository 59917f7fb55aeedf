# metrics.csv in ${paths.output_dir}/csv; a run resumed into its own directory (ckpt_path=last) keeps its rows
csv:
  _target_: callbacks.ResumableCSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: ""
