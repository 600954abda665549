"""The data side: loaders for real formats, converted once into the contract (z-up, metres, the 9
joints in contract order), 15 Hz windows, splits and augmentation, and a procedural interaction
generator that writes CoMaD-format episodes.

Plain numpy throughout; ``interact.data.torch_dataset`` is the only module that imports torch.

- ``comad``: CoMaD on disk (``Episode``, ``load_episode``, ``iter_episodes``, ``write_episode``)
- ``windows``: 15 Hz windows (``Windows``, ``make_windows``, ``role_swap``, ``split_episodes``)
- ``generate``: synthetic HH and HR episodes (``generate_episodes``, ``generate_dataset``)
- ``amass``, ``pairs``: single-person sequences and synthetic two-person pairs
- ``cmu``: CMU-Mocap two-person sequences (MRT's preprocessed arrays)
"""
