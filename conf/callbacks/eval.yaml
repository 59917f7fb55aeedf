rich_progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
bop_results:
  _target_: callbacks.BOPResultsWriter
  dirpath: ${paths.output_dir}
  filename: results.csv
