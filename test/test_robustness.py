"""The robustness study's claims (doc/science.md), on its two telling cases."""

from tendon_actuator_sim import robustness


def test_a_wrong_driver_gain_defeats_tuned_but_not_the_wide_band_integral():
    cases = ['nominal', 'driver gain -30 %']
    tuned = {r.name: r for r in robustness.run(robustness.TUNED, selected=cases)}
    wide = {r.name: r for r in robustness.run(robustness.WIDE_BAND, selected=cases)}
    # TUNED's 3 N integral band leaves a 30 % low driver gain 5-7 % short after 3 s.
    assert tuned['driver gain -30 %'].true['sse'] > 0.05
    assert wide['driver gain -30 %'].true['sse'] < robustness.GOAL_SSE
    for r in wide.values():
        assert r.true['rise'] < robustness.GOAL_RISE and r.load_cell['sse'] < robustness.GOAL_SSE
    text = robustness.table(list(tuned.values()))
    assert text.count('\n| ') == 2 and 'driver gain -30 %: ' in text
