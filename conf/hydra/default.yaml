# Run and sweep directories under outputs/, with microseconds so parallel jobs never collide.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d_%H-%M-%S-%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
# every multirun writes <task_name>.md / .csv into its sweep directory: one row per job and
# test condition, the swept overrides and the test metrics (callbacks/sweep_tables.py)
callbacks:
  sweep_table:
    _target_: callbacks.sweep_tables.SweepTableWriter
    tables: [sweep]
    name: ${task_name}
