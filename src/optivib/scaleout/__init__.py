"""Scale-out on Dask: one recording split across workers with the serial run's results
(:func:`track_on_cluster`), and campaigns of many recordings (:func:`run_batch`).

A cluster is a :class:`distributed.Client` (:func:`open_cluster`: a local cluster of worker processes
or an existing scheduler, e.g. one started by dask-jobqueue on SLURM).
"""

from ._batch import SUMMARY_COLUMNS, BatchResult, Recording, SpectrumOptions, read_manifest, run_batch
from ._chunks import ChunkPlan, plan_chunks, track_on_cluster
from ._cluster import open_cluster

__all__ = ["BatchResult", "ChunkPlan", "Recording", "SUMMARY_COLUMNS", "SpectrumOptions", "open_cluster",
           "plan_chunks", "read_manifest", "run_batch", "track_on_cluster"]
