"""One process of a multi-process test: ``gsj ARGS`` with the rows each loader yields traced.

    TRACE=FILE python tests/_mp_child.py gsj-args...

Every batch a records or synthetic loader yields here (training, validation, gsj eval) appends
one JSON line ``{"split", "shuffle", "ids"}`` to FILE, where ``ids`` are the batch's valid
``record_index`` values (records) or ``scene`` values (the synthetic source, where scene = the
sample's index). The detector's rows are traced from ``parallel.process_block``. The test reads
the files to check that the processes read disjoint shares.
"""

import json
import os
import sys


def main() -> int:
    trace = os.environ.get("TRACE")
    from gsj.cli import main as gsj_main
    from gsj.train import data as tdata
    from gsj.train import parallel as par

    def emit(rec):
        if trace:
            with open(trace, "a") as f:
                f.write(json.dumps(rec) + "\n")

    class Traced:
        def __init__(self, it, split, shuffle):
            self.it, self.split, self.shuffle = it, split, shuffle

        def __iter__(self):
            return self

        def __next__(self):
            b = next(self.it)
            key = "record_index" if "record_index" in b else "scene"
            valid = b["valid"] if "valid" in b else [True] * len(b[key])
            emit({"split": self.split, "shuffle": bool(self.shuffle),
                  "ids": [int(i) for i, v in zip(b[key], valid) if v]})
            return b

        def get_state(self):
            return self.it.get_state()

        def set_state(self, s):
            self.it.set_state(s)

    import gsj.records as records
    real_records, real_synthetic = records.make_supervisor_loader, tdata._synthetic_loader

    def make_supervisor_loader(records_dir, split, **kw):
        return Traced(real_records(records_dir, split, **kw), split, kw.get("shuffle", True))

    def synthetic_loader(cfg, split, **kw):
        return Traced(real_synthetic(cfg, split, **kw), split, kw.get("shuffle"))

    records.make_supervisor_loader = make_supervisor_loader  # training (gsj.train.data) and gsj eval
    records.loader.make_supervisor_loader = make_supervisor_loader
    tdata._synthetic_loader = synthetic_loader

    real_block = par.process_block

    def process_block(rows, *a, **kw):
        out = real_block(rows, *a, **kw)
        if out.dtype.kind in "iu":  # the rows (not the flip flags)
            emit({"split": "detector", "shuffle": True, "ids": [int(r) for r in out]})
        return out

    par.process_block = process_block
    return gsj_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())
