# Snakemake profile for a Slurm cluster (snakemake-executor-plugin-slurm):
#   snakemake -s workflows/Snakefile --configfile workflows/config.yaml --profile workflows/profiles/slurm
# OUT (the config's `out`) and the rangebody binary must be on a filesystem every node sees.
executor: slurm
jobs: 100
latency-wait: 60
default-resources:
  slurm_account: "YOUR_ACCOUNT"
  slurm_partition: "YOUR_PARTITION"
  mem_mb: 8000
  runtime: 60
set-resources:
  simulate:
    mem_mb: 16000
