"""core.livelink: both Live Link Face CSV forms, rate inference, dropped frames, refusals, and the writer."""

import os

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench.bench_retarget import LIVELINK_PATH
from core import livelink
from core.livelink import APP_WEIGHT_ORDER, EYE_COLUMNS, HEAD_COLUMNS, LiveLinkFormatError
from core.retarget import ARKIT_NAMES


def _app_csv(path, n=6, rate=60, drop=(), columns=None, start="07:44:57:00.000", override=None):
    """A CSV in the app's form: ``n`` rows at ``rate`` Hz (timecode rate = rate), rows in ``drop`` left out."""
    columns = list(columns or (("Timecode", "BlendShapeCount") + APP_WEIGHT_ORDER + HEAD_COLUMNS + EYE_COLUMNS))
    hours, minutes, seconds, frame = (int(x) for x in start.split(".")[0].split(":"))
    base = hours * 3600 + minutes * 60 + seconds + frame / rate
    lines = [",".join(columns)]
    for i in range(n):
        if i in drop:
            continue
        cells = []
        for column in columns:
            if column == "Timecode":
                cells.append(livelink.format_timecode(base + i / rate, rate))
            elif column == "BlendShapeCount":
                cells.append("61")
            else:
                cells.append(f"{(hash(column) % 97) / 97 * 0.5 + 0.001 * i:.6f}")
        lines.append(",".join(cells))
    for row, text in (override or {}).items():
        lines[row] = text
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_shared_recording_frame_number_form():
    if not LIVELINK_PATH.exists():
        pytest.skip(f"shared data not found: {LIVELINK_PATH}")
    take = livelink.read(LIVELINK_PATH)
    assert take.form == "frame_number" and take.weights.shape == (180, 52)
    assert take.rate == 60 and take.rate_source.startswith("assumed")
    assert take.dropped == 7 and take.n_samples == 187               # 5375740 → 5375748
    assert take.samples[6] == 13
    assert 0.9 < take.weights[:, ARKIT_NAMES.index("eyeBlinkLeft")].max() <= 1
    np.testing.assert_allclose(take.head[0], [0.059838, 0.018487, -0.113728])
    assert livelink.read(LIVELINK_PATH, rate=30).rate_source == "override"


def test_app_form_columns_by_name_rate_inferred_and_dropped_frames(tmp_path):
    path = _app_csv(tmp_path / "a.csv", n=80, drop=(10, 11, 40))
    take = livelink.read(path)
    assert take.form == "app" and take.rate == 60 and take.rate_source == "inferred from the timecodes"
    assert take.dropped == 3 and len(take.samples) == 77 and take.n_samples == 80
    assert take.start_timecode == "07:44:57:00.000"
    # The same values in another column order read the same.
    shuffled = ["Timecode", "BlendShapeCount"] + list(reversed(APP_WEIGHT_ORDER + HEAD_COLUMNS + EYE_COLUMNS))
    other = livelink.read(_app_csv(tmp_path / "b.csv", n=80, drop=(10, 11, 40), columns=shuffled))
    np.testing.assert_array_equal(other.weights, take.weights)
    np.testing.assert_array_equal(other.head, take.head)
    jaw = take.weights[:, ARKIT_NAMES.index("jawOpen")]
    assert np.allclose(jaw[1:] - jaw[:-1] > 0, True)


def test_rate_inferred_at_30_and_overridden(tmp_path):
    take = livelink.read(_app_csv(tmp_path / "a.csv", n=50, rate=30))
    assert take.rate == 30 and take.dropped == 0
    assert livelink.read(tmp_path / "a.csv", rate=60).dropped == 49          # every other 60 Hz frame is missing


def test_writer_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    weights = rng.uniform(0, 1, (20, 52))
    head, eyes = rng.normal(0, 0.1, (20, 3)), rng.normal(0, 0.1, (20, 6))
    samples = np.r_[0:10, 12:22]
    livelink.write(tmp_path / "out.csv", weights, 60, head=head, eyes=eyes, samples=samples, start_seconds=3600.5)
    header = (tmp_path / "out.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["Timecode", "BlendShapeCount"] and header[2] == "EyeBlinkLeft" and len(header) == 63
    back = livelink.read(tmp_path / "out.csv")
    np.testing.assert_allclose(back.weights, weights, atol=1e-8)
    np.testing.assert_allclose(back.head, head, atol=1e-8)
    np.testing.assert_allclose(back.eyes, eyes, atol=1e-8)
    np.testing.assert_array_equal(back.samples, samples)
    assert back.rate == 60 and back.start_timecode == "01:00:00:30.000"
    with pytest.raises(ValueError, match="must be finite"):
        livelink.write(tmp_path / "x.csv", np.full((2, 52), np.nan), 60)
    with pytest.raises(ValueError, match="whole number of frames"):
        livelink.write(tmp_path / "x.csv", weights, 29.97)
    assert not (tmp_path / "x.csv").exists()


def test_sniff_tells_the_forms_from_an_orthoface_csv(tmp_path):
    assert livelink.sniff(_app_csv(tmp_path / "a.csv"))
    (tmp_path / "o.csv").write_text("frame,time,Chin_X,Chin_Y,Chin_Z\n1,0,0,0,0\n")
    assert not livelink.sniff(tmp_path / "o.csv") and not livelink.sniff(tmp_path / "absent.csv")


@pytest.mark.parametrize(("change", "message"), [
    ("missing", "missing blendshape column: JawOpen"),
    ("text", r"line 3, column JawOpen: 'abc' is not a number"),
    ("backwards", "does not come after .* \\(timecodes must increase\\)"),
    ("empty", "has a header but no rows"),
    ("header", "not a Live Link Face CSV"),
    ("timecode", "is not HH:MM:SS:FF.mmm"),
    ("short", "line 2: 5 cells"),
    ("infinite", "is not finite"),
    ("duplicate", "appears twice"),
])
def test_bad_csvs_are_refused_with_a_clear_message(tmp_path, change, message):
    path = tmp_path / "bad.csv"
    if change == "missing":
        columns = [c for c in ("Timecode", "BlendShapeCount") + APP_WEIGHT_ORDER if c != "JawOpen"]
        _app_csv(path, columns=columns)
    elif change == "empty":
        _app_csv(path, n=0)
    elif change == "duplicate":
        _app_csv(path, columns=("Timecode", "BlendShapeCount") + APP_WEIGHT_ORDER + ("JawOpen",))
    else:
        _app_csv(path)
        lines = path.read_text().splitlines()
        cells = lines[2].split(",")
        if change == "text":
            cells[2 + APP_WEIGHT_ORDER.index("JawOpen")] = "abc"
        elif change == "backwards":
            cells[0] = lines[1].split(",")[0]
        elif change == "header":
            lines[0] = "frame,time," + lines[0]
        elif change == "timecode":
            cells[0] = "12:00"
        elif change == "short":
            lines[1] = ",".join(lines[1].split(",")[:5])
        elif change == "infinite":
            cells[5] = "inf"
        lines[2] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LiveLinkFormatError, match=message) as error:
        livelink.read(path)
    assert str(error.value).startswith(str(path))


def test_frame_numbers_that_go_backwards_or_repeat_are_refused(tmp_path):
    header = "frame_number,subframe," + ",".join(APP_WEIGHT_ORDER)
    row = ",".join(["0.5"] * len(APP_WEIGHT_ORDER))
    path = tmp_path / "f.csv"
    path.write_text(f"{header}\n10,0.1,{row}\n12,0.1,{row}\n12,0.2,{row}\n")
    with pytest.raises(LiveLinkFormatError, match="line 4: frame_number 12 does not follow 12"):
        livelink.read(path)
    path.write_text(f"{header}\n10,0.1,{row}\n12,0.1,{row}\n")
    take = livelink.read(path)
    assert take.dropped == 1 and "HeadYaw" in take.warnings[0] and (take.head == 0).all()
    with pytest.raises(LiveLinkFormatError, match="rate override must be a positive"):
        livelink.read(path, rate=0)


@given(data=st.data())
def test_any_damaged_csv_is_read_or_refused_with_a_format_error(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("fuzz")
    path = _app_csv(folder / "a.csv", n=4)
    text = path.read_text()
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(text)))
        cut = data.draw(st.integers(0, 12))
        insert = data.draw(st.text(alphabet=",:.\n0123456789-eE naif\"\r\x00", max_size=6))
        text = text[:at] + insert + text[at + cut:]
    path.write_text(text)
    try:
        take = livelink.read(path)
    except LiveLinkFormatError as error:
        assert str(error).startswith(str(path))
    else:
        assert take.weights.shape[1] == 52 and np.isfinite(take.weights).all() and take.samples[0] == 0


def test_writer_gives_the_users_umask_and_names_a_missing_folder(tmp_path):
    livelink.write(tmp_path / "out.csv", np.zeros((3, 52)), 60)
    mask = os.umask(0o022)
    os.umask(mask)
    assert (tmp_path / "out.csv").stat().st_mode & 0o777 == 0o666 & ~mask     # not mkstemp's 0600
    with pytest.raises(FileNotFoundError, match=f"the folder {tmp_path / 'missing'} does not exist"):
        livelink.write(tmp_path / "missing" / "out.csv", np.zeros((3, 52)), 60)
    assert list(tmp_path.iterdir()) == [tmp_path / "out.csv"]
