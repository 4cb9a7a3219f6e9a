"""``python -m zoo.demo`` (``make demo``): the main job on the embedded default.

Collects the default dataset on first use (``data.dir``, default ``data/default``), then prints
its summary and the DataModule's split sizes.
"""

from __future__ import annotations

import time
from pathlib import Path

from zoo.errors import exit_on_user_error

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


@exit_on_user_error
def main(data_dir: str = "data/default") -> None:
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from zoo.collect import format_summary, summarise

    start = time.perf_counter()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="collect", overrides=[f"data.dir={data_dir}"])
    dm = instantiate(cfg.data)
    dm.prepare_data()
    print(f"[demo] dataset {data_dir}: {format_summary(summarise(data_dir))}")
    dm.setup("fit")
    print(f"[demo] splits: {dm.summary()['splits']}  ({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
