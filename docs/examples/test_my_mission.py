"""An example of your own loop-in-the-mock test, run by pytest with the station installed
(the ``lockstep_flight`` fixture comes from the station's pytest plugin). Copy it next to your
missions and point it at yours. Each flight runs in lockstep: seconds of wall time, the same
result on a fast or a loaded machine."""

from pathlib import Path

MISSION = Path(__file__).resolve().parents[2] / "missions" / "circle.toml"


def test_circle_flies_within_its_limits(lockstep_flight):
    flight = lockstep_flight(MISSION)
    assert flight.exit_code == 0, flight.reason
    assert flight.summary["rmse_m"] < 0.15
    # the mock's own account of its true plant: no setpoint above u_max reached it
    assert flight.mock_summary["umax"]["violations"] == 0


def test_circle_in_a_steady_wind(lockstep_flight):
    flight = lockstep_flight(MISSION, mock_options={"wind": "1,0,0"}, seed=3)
    assert flight.exit_code == 0, flight.reason
    # 1 m/s of wind costs the bundled model's circle ~0.44 m of RMSE (seed 3, measured)
    assert flight.summary["rmse_m"] < 0.6
