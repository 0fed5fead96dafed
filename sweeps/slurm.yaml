# The seeds sweep as a SLURM job array (hydra-submitit-launcher); every job is one train.py run.
#   python train.py -m --config-dir sweeps --config-name slurm hydra.launcher.partition=<partition>
# Print the composed launcher config without a cluster:
#   python train.py --config-dir sweeps --config-name slurm --cfg hydra -p hydra.launcher
# Any sweep runs on SLURM with the override hydra/launcher=submitit_slurm plus these keys.
defaults:
  - seeds
  - override hydra/launcher: submitit_slurm
  - _self_

threads: ${hydra:launcher.cpus_per_task}   # torch threads = the CPUs SLURM gives each job

hydra:
  launcher:
    partition: ${oc.env:SLURM_PARTITION,null}   # sbatch --partition (or hydra.launcher.partition=...)
    account: null            # sbatch --account
    timeout_min: 720         # sbatch --time, minutes per job (a 3000-episode run: a few hours on 4 CPUs)
    cpus_per_task: 4         # sbatch --cpus-per-task
    mem_gb: 8                # sbatch --mem
    gpus_per_node: 0         # training is CPU-only
    array_parallelism: 16    # jobs of the array running at once
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # sbatch scripts and logs
    setup: []                # shell lines run before each job, e.g. ["source .venv/bin/activate"]
    # preemption and time-outs: submitit signals the job (SIGUSR2, then SLURM's SIGTERM), train.py saves
    # last.pt at the end of its batch, submitit requeues the job, and the requeued train.py finds its
    # unfinished run in its own run dir and resumes it exactly (README, "Preemption")
    max_num_timeout: 3       # requeues after a time-out (preemptions requeue without a limit)
