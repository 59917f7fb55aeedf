# Process settings of the command-line tools (train.py, eval.py, predict.py, python -m dgecn.benchmarks.*), not the model's.
malloc: reuse    # reuse: glibc serves PyTorch's big CPU tensors from the heap and keeps freed memory for the next step instead of
                 # a fresh mmap per tensor (page faults 150-230 -> 14-19 thousand a default synth step): 0.86-0.99x the step time,
                 # 0.91x on average, alternated in one process, peak memory +5 % (dgecn/allocator.py, the log) | system: glibc's defaults
