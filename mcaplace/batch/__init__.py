"""`mcaplace batch`'s parts: the manifest, the task graph, the cluster and its waves, the summary. The
stage (mcaplace.stages.batch) ties them together with the tasks Dask workers run
(mcaplace.stages.batch_tasks: each calls a stage)."""
