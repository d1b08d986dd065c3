"""Credentials in URLs: hidden in everything shown."""

import pytest

from uavrl.records.urls import masked, masked_values, scrub


@pytest.mark.parametrize("url, shown", [
    ("postgresql://uavrl:s3cretpw@127.0.0.1:9/optuna", "postgresql://uavrl:***@127.0.0.1:9/optuna"),
    ("postgresql+psycopg://u:p%40ss@db.example.com/optuna", "postgresql+psycopg://u:***@db.example.com/optuna"),
    ("https://bob:token@mlflow.example.com/", "https://bob:***@mlflow.example.com/"),
    ("postgresql://uavrl@127.0.0.1/optuna", "postgresql://uavrl@127.0.0.1/optuna"),  # no password: as it was
    ("sqlite:///runs/optuna.db", "sqlite:///runs/optuna.db"),
    ("http://127.0.0.1:5000", "http://127.0.0.1:5000"),
    ("recipes/quick.yaml", "recipes/quick.yaml"),
])
def test_masked_hides_the_password_only(url, shown):
    assert masked(url) == shown


def test_params_and_driver_messages_lose_the_password():
    url = "postgresql://u:p%40ss@h/db"
    assert masked_values({"tracking.tracking_uri": url, "seed": 3}) == {"tracking.tracking_uri": masked(url), "seed": 3}
    text = scrub(f"password authentication failed (p@ss, p%40ss) for {url}", url)
    assert "p@ss" not in text and "p%40ss" not in text and masked(url) in text
