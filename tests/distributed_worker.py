"""One process of the 2-process ``jax.distributed`` sweep test (tests/test_distributed.py), or, with
``--single``, the same sweep in one process: the reference it must equal.

    python tests/distributed_worker.py PORT PROCESS_ID OUT.npz   (two of them, ids 0 and 1)
    python tests/distributed_worker.py --single OUT.npz
"""

import sys

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)


def main(argv):
    if argv[0] == "--single":
        out, pid = argv[1], 0
    else:
        port, pid, out = argv[0], int(argv[1]), argv[2]
        # the existing engine: one coordinator on 127.0.0.1, each process with its own CPU device
        jax.distributed.initialize(coordinator_address=f"127.0.0.1:{port}", num_processes=2, process_id=pid)
    from otmjax import batch_params, scenes, simulate, sweep
    from otmjax.distributed import multistart

    scene, params = scenes.get("terzaghi", height=1.0, spacing=0.25, probe_depths=(0.5, 1.0))
    # 6 members, 3 on each process; E rather than τ0, which the default (auto: none on this column) does not use
    batch = batch_params(params, k=[1e-6, 3e-6, 1e-5], E=[float(params.E), 2 * float(params.E)])
    res = sweep(scene, batch, t_end=0.02)
    # a multi-start fit of k from data of the run at k = 3e-6: one start on each process
    true = simulate(scene, params.replace(k=3e-6), t_end=0.02)
    data = {name: (np.asarray(true.times), np.asarray(rec["pw"])) for name, rec in true.probes.items()}
    # each iterate at its own dt: at k = 3e-6 simulate's (the data's). k is so weakly informed by 0.02 s of data
    # that a dt 2 % off (Bounded's steps rounded to whole chunks, before) fitted k = 1.08e-6 instead of 3e-6
    multi = multistart(scene, params, data, [{"k": 1e-6}, {"k": 1e-5}], fit=("k",), method="levenberg-marquardt",
                       steps=20, noise={name: 0.01 for name in data})
    if pid == 0:
        np.savez(out, times=np.asarray(res.times), devices=res.info["devices"], processes=res.info["processes"],
                 fitted=multi["fitted"], loss=multi["loss"], best=multi["best"], local=sorted(multi["local"]),
                 **{f"{name}.pw": np.asarray(rec["pw"]) for name, rec in res.probes.items()})


if __name__ == "__main__":
    main(sys.argv[1:])
