"""The SAC-update suite's timed updates."""

import migration.bench.sac_update as sac_update


def test_the_sac_suite_gives_every_timed_update_a_batch_no_update_has_written_into(monkeypatch):
    # the loss writes its TD errors into its batch, and a compiled update is specialised on the
    # batch's keys: a batch used twice fails its guards
    def checking_mode(mode, width, activation="relu"):
        def step(batch):
            assert "td_error" not in batch, "a batch an update has written into"
            batch.set("td_error", batch["action"][:, 0])
            return batch

        return step

    monkeypatch.setattr(sac_update, "make_mode", checking_mode)
    monkeypatch.setattr(sac_update, "update_flops", lambda width, batch_size: 1)
    records = sac_update.measure(16, 8, 1, ["eager", "compiled"], rounds=2, updates=9)
    assert {r.name for r in records} >= {"sac/eager/2x16/relu/batch=8/threads=1"}
