"""Screenshots of the MLflow UI on a study (for docs/make_screenshots.sh): the runs of
the experiment in chart view, filtered to the study's children (one bar per
(algorithm, seed)), the charts narrowed to the comparison a user makes. Needs
selenium and Debian's chromium and chromium-driver.

    python docs/mlflow_shots.py URL EXPERIMENT_ID PARENT_RUN_ID OUT.png REGEX [OUT.png REGEX ...]
"""

from __future__ import annotations

import sys
import time

from selenium import webdriver
from selenium.common.exceptions import StaleElementReferenceException
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.actions.action_builder import ActionBuilder
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys


def _click_text(driver, text: str, tries: int = 5, by: str = By.CSS_SELECTOR,
                selector: str = "button, [role=button], div") -> bool:
    # The page still renders while it is searched (slow on a loaded machine): an element
    # found may be gone when it is read, so the search starts again.
    for _ in range(tries):
        try:
            for el in driver.find_elements(by, selector):
                if (el.text or el.get_attribute("aria-label") or "").strip() == text and el.is_displayed():
                    el.click()
                    return True
            return False
        except StaleElementReferenceException:
            time.sleep(2)
    return False


def _click_at(driver, x: int, y: int) -> None:
    a = ActionBuilder(driver)
    a.pointer_action.move_to_location(x, y)
    a.pointer_action.click()
    a.perform()


def main() -> None:
    url, exp, parent = sys.argv[1:4]
    shots = list(zip(sys.argv[4::2], sys.argv[5::2], strict=True))
    opts = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1600,1250",
                "--force-device-scale-factor=1", "--disable-dev-shm-usage"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
    try:
        driver.get(f"{url}/#/experiments/{exp}/runs")
        time.sleep(8)
        _click_text(driver, "Close")  # the assistant panel
        _click_text(driver, "Model training")
        time.sleep(3)
        search = driver.find_element(By.CSS_SELECTOR, "input[placeholder^='metrics.rmse']")
        # Only the study's own children (each (algorithm, seed) a bar), found by their parent
        # run's id: another study's parent, listed first when newer, stays out.
        search.send_keys(f"tags.mlflow.parentRunId = '{parent}'", Keys.ENTER)
        time.sleep(5)
        expand = next(b for b in driver.find_elements(By.CSS_SELECTOR, "button")
                      if b.is_displayed() and 200 < b.location["y"] < 300 and b.size["width"] == 24)
        expand.click()  # the one parent listed now: unfold it, its children are the bars
        time.sleep(4)
        search = driver.find_element(By.CSS_SELECTOR, "input[placeholder^='metrics.rmse']")
        charts, charts_size = search.location, search.size
        # The chart view: the second of the three view toggles left of the search box
        # (its input starts after the magnifier icon; the toggles are 40 px apart).
        _click_at(driver, charts["x"] - 118, charts["y"] + charts_size["height"] // 2)
        time.sleep(8)
        # The charts show the first 10 runs by default: the eye in the run list's header,
        # left of "Run Name", has "Show all runs".
        name = next(e for e in driver.find_elements(By.XPATH, "//*[normalize-space(text())='Run Name']") if e.is_displayed())
        _click_at(driver, name.location["x"] - 65, name.location["y"] + name.size["height"] // 2)
        time.sleep(2)
        if not _click_text(driver, "Show all runs", by=By.XPATH, selector="//*[normalize-space(text())='Show all runs']"):
            raise SystemExit("mlflow_shots: the run list's header has no 'Show all runs' (has the UI changed?)")
        time.sleep(2)
        a = ActionBuilder(driver)  # the pointer off the run list: a hovered run fades the others' bars
        a.pointer_action.move_to_location(60, 700)
        a.perform()
        time.sleep(2)
        box = driver.find_element(By.CSS_SELECTOR, "input[placeholder='Search metric charts']")
        for out, regex in shots:
            box.send_keys(Keys.CONTROL, "a")  # clear() does not reach the page's own state
            box.send_keys(Keys.DELETE)
            box.send_keys(regex)
            time.sleep(6)
            driver.save_screenshot(out)
            print(f"wrote {out}")
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
