"""The dataset: what each stored array means (``schema``), the HDF5 writer and reader
(``dataset``), the data stage (``generate``), whole-file checks (``check``), windows as a torch
``Dataset`` (``windows``), and exports for other tools (``export``)."""
