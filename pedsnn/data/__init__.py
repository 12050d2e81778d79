"""Data layer (SPEC §3–§4).

- `dvspedx`: DVS-PedX layout reader (sequence discovery, frame names, labels).
- `cache`: 64x64 grey frame cache, atomic and keyed on the source files and parameters.
- `clips`: T-frame windows with stride inside sequences (`ClipTable`).
- `splits`: `paper` / `grouped` / JAAD-official splits, split manifest, leakage audit.
- `augment`: clip-consistent augmentation (`draw`, `apply`).
- `datasets`: `prepare(cfg, run_dir) -> Prepared`, `make_loader`, `class_weights`, `oversample_factor`.
- `audit`: the `pedsnn audit` command.

Submodules are imported on use (torch is only needed by `datasets`).
"""
