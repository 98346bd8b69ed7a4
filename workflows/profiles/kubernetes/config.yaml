# Snakemake profile for Kubernetes (snakemake-executor-plugin-kubernetes, with
# snakemake-storage-plugin-fs for the stamps). Every pod mounts the claim `rangebody-data`
# at /data, where the config's `out` must point (out: /data/subjects): the archives stay there
# and are never staged; only the small stamps go through the storage plugin. The image needs
# rangebody on its PATH (workflows/Dockerfile). Not tried here: this machine has no cluster.
executor: kubernetes
jobs: 50
container-image: "REGISTRY/rangebody-snakemake:latest"
kubernetes-namespace: "default"
kubernetes-persistent-volumes: ["rangebody-data:/data"]
default-storage-provider: fs
default-storage-prefix: /data/stamps
