"""Calibration records: every calibration a station performs, in a SQL database.

Owns `CalibrationRecord`, `record_from_report()`, `RecordStore`, `add_record()` and
`default_url()`.
SQLAlchemy Core, one table; SQLite by default (a file under the user's data directory), any
SQLAlchemy URL instead (a production line sets ``postgresql+psycopg2://...`` in the settings or
in the environment variable ``COMPASS_STUDIO_RECORDS_URL``): a configuration change, no code.

The schema is versioned (`SCHEMA_VERSION`, kept in the table `compass_studio_schema`); a
database written before versioning (no such table: version 0) is migrated in place when a
store opens it, and a newer one is refused. Several processes may write one store at once
(SQLite waits up to `SQLITE_BUSY_TIMEOUT_S` for a lock; the first open creates or migrates the
schema, the others find it done). Every failure is a `RecordStoreError` with a one-line
message (the URL without its password; never the SQL).

Imports: SQLAlchemy (about 0.2-0.5 s) is imported only when a store is opened through it. A
record added to an existing SQLite file whose schema is already this version goes in through the
standard library's `sqlite3` (`add_record`): the schema is still defined once, by `make_table`
(the fast path only inserts, by the column names `_to_row` gives, the values as SQLAlchemy's
SQLite dialect stores them); a missing, older or unreadable store takes the SQLAlchemy path,
which creates or migrates it.

Blocking I/O: call it from the CLI's thread or a worker thread (the GUI: `run_in_executor`),
never on the event loop's thread in the middle of a stream. A `RecordStore` may be shared by
threads (SQLAlchemy's engine pools connections; each call uses its own transaction).
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import os
import sqlite3
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, TypeVar

from compass_studio.calibration.model import RECORDED_FIGURES, Matrix3, QualityReport, Vector3
from compass_studio.files.calfile import CalibrationFile
from compass_studio.files.paths import user_data_dir
from compass_studio.files.recording import atomic_open

if TYPE_CHECKING:
    import sqlalchemy as sa

T = TypeVar("T")

URL_ENVIRONMENT_VARIABLE = "COMPASS_STUDIO_RECORDS_URL"
TABLE_NAME = "calibration_records"
VERSION_TABLE_NAME = "compass_studio_schema"
#: 0: the first release's table (no version table); 1: + `source` (what was calibrated);
#: 2: + the predicted heading error figures; 3: + `operator` and `batch` (a production line);
#: 4: + `sensor` (null = mag) and `inertial` (the accelerometer's or gyroscope's figures as
#: JSON text).
SCHEMA_VERSION = 4
SQLITE_BUSY_TIMEOUT_S = 30.0
_PREPARE_TRIES = 5


class RecordStoreError(Exception):
    """The record store cannot be used (unreachable, corrupt, read-only, newer schema, ...).

    `str()` is one line; `bad_url` says the URL itself is malformed (bad input)."""

    def __init__(self, message: str, *, bad_url: bool = False) -> None:
        super().__init__(" ".join(message.split()))
        self.bad_url = bad_url


def _reason(exc: BaseException) -> str:
    """The driver's own message, first line only (SQLAlchemy appends the SQL and a link)."""
    orig = getattr(exc, "orig", None)
    text = str(orig if orig is not None else exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def display_url(url: str) -> str:
    """`url` with its password hidden."""
    if sqlite_path(url) is not None:
        return url  # a file: no password (and no SQLAlchemy import)
    import sqlalchemy as sa

    try:
        return sa.engine.make_url(url).render_as_string(hide_password=True)
    except sa.exc.ArgumentError:
        return url


def _engine_options(url: str) -> dict[str, Any]:
    if url.startswith("sqlite"):
        return {"connect_args": {"timeout": SQLITE_BUSY_TIMEOUT_S}}
    return {"pool_pre_ping": True}


def sqlite_path(url: str) -> Path | None:
    """The file of a SQLite URL (None for other databases and in-memory SQLite)."""
    if not url.startswith("sqlite:///") or url.startswith("sqlite:///:memory:"):
        return None
    return Path(url.removeprefix("sqlite:///").split("?", 1)[0])


def check_url(url: str) -> None:
    """RecordStoreError (bad_url) unless `url` is a database URL SQLAlchemy can parse."""
    if sqlite_path(url) is not None:
        return  # every "sqlite:///PATH" parses
    import sqlalchemy as sa

    try:
        sa.engine.make_url(url)
    except sa.exc.ArgumentError as exc:
        raise RecordStoreError(
            f"--records {url}: not a database URL ({_reason(exc)})", bad_url=True
        ) from None


def default_url() -> str:
    """`COMPASS_STUDIO_RECORDS_URL` if set, else a SQLite file under `user_data_dir()`."""
    url = os.environ.get(URL_ENVIRONMENT_VARIABLE)
    if url:
        return url
    return f"sqlite:///{user_data_dir() / 'records.sqlite3'}"


@dataclass(frozen=True)
class CalibrationRecord:
    """One calibration performed on a station. `id` is None until stored."""

    serial: int | None
    firmware: str | None
    created: dt.datetime
    model: int
    offset_ut: Vector3
    soft_iron_inverse: Matrix3
    field_ut: float | None
    fit_error_pct: float | None
    rms_residual_ut: float | None
    gaps_pct: float | None
    variance_pct: float | None
    wobble_pct: float | None
    sample_count: int
    verdict: str
    reasons: str = ""
    written: bool = False
    source: str | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_km: float | None = None
    expected_field_ut: float | None = None
    field_deviation_pct: float | None = None
    dip_deg: float | None = None
    expected_inclination_deg: float | None = None
    dip_std_deg: float | None = None
    saturated_fraction: float | None = None
    # calibration v2: the predicted heading error (95 %, deg; quality.py, heading_error.py)
    predicted_heading_error_deg: float | None = None
    predicted_heading_rms_deg: float | None = None
    station: str | None = None
    operator: str | None = None
    batch: str | None = None
    # schema 4: which sensor ("mag", "accel", "gyro"; None in older records = mag) and, for the
    # accelerometer and gyroscope, their calibration's figures as compact JSON text
    sensor: str | None = None
    inertial: str | None = None
    id: int | None = None


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def record_from_report(
    report: QualityReport,
    *,
    serial: int | None,
    firmware: str | None = None,
    written: bool = False,
    location: tuple[float, float, float] | None = None,
    station: str | None = None,
    created: dt.datetime | None = None,
    source: str | None = None,
    operator: str | None = None,
    batch: str | None = None,
) -> CalibrationRecord:
    """A record of `report` (a refused report without a fit is recorded too, model 0)."""
    f = report.figures
    fit = report.fit
    identity = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    figures: dict[str, Any] = {name: _finite(getattr(f, name)) for name in RECORDED_FIGURES}
    return CalibrationRecord(
        serial=serial,
        firmware=firmware,
        created=created or dt.datetime.now(dt.UTC),
        model=int(fit.model) if fit else 0,
        offset_ut=fit.offset_ut if fit else (0.0, 0.0, 0.0),
        soft_iron_inverse=fit.soft_iron_inverse if fit else identity,
        sample_count=f.sample_count,
        verdict=report.verdict.value,
        reasons="; ".join(r.message for r in report.reasons),
        written=written,
        source=source,
        lat_deg=location[0] if location else None,
        lon_deg=location[1] if location else None,
        alt_km=location[2] if location else None,
        station=station,
        operator=operator,
        batch=batch,
        sensor="mag",
        **figures,
    )


def record_from_file(
    cal: CalibrationFile,
    *,
    serial: int | None,
    firmware: str | None,
    written: bool,
    source: str,
    created: dt.datetime | None = None,
) -> CalibrationRecord:
    """A record of a saved calibration file written to a unit (`calibrate --from`): the file's
    coefficients and the figures it carries (None where it carries none), the unit's identity,
    and whether the unit confirmed it."""
    q = cal.quality

    def number(name: str) -> float | None:
        value = q.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            return None
        return _finite(float(value))

    figures: dict[str, Any] = {name: number(name) for name in RECORDED_FIGURES}
    figures.update(field_ut=_finite(cal.field_ut), fit_error_pct=_finite(cal.fit_error_pct))
    verdict, reasons, count = q.get("verdict"), q.get("reasons"), q.get("sample_count")
    where = cal.location or {}
    return CalibrationRecord(
        serial=serial,
        firmware=firmware,
        created=created or dt.datetime.now(dt.UTC),
        model=int(cal.model),
        offset_ut=cal.offset_ut,
        soft_iron_inverse=cal.soft_iron_inverse,
        sample_count=count if isinstance(count, int) and not isinstance(count, bool) else 0,
        verdict=verdict if isinstance(verdict, str) else "unknown",
        reasons=reasons if isinstance(reasons, str) else "",
        written=written,
        source=source,
        lat_deg=where.get("lat_deg"),
        lon_deg=where.get("lon_deg"),
        alt_km=where.get("alt_km"),
        sensor="mag",
        **figures,
    )


#: columns newer than the first schema (an older table gets them added, see RecordStore)
_ADDED_FLOAT_COLUMNS = ("predicted_heading_error_deg", "predicted_heading_rms_deg")
_FLOAT_COLUMNS = (
    "field_ut",
    "fit_error_pct",
    "rms_residual_ut",
    "gaps_pct",
    "variance_pct",
    "wobble_pct",
    "lat_deg",
    "lon_deg",
    "alt_km",
    "expected_field_ut",
    "field_deviation_pct",
    "dip_deg",
    "expected_inclination_deg",
    "dip_std_deg",
    "saturated_fraction",
    *_ADDED_FLOAT_COLUMNS,
)
_OFFSET_COLUMNS = ("offset_x_ut", "offset_y_ut", "offset_z_ut")
_SOFT_COLUMNS = ("w_xx", "w_yy", "w_zz", "w_xy", "w_xz", "w_yz")
_SOFT_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
#: CSV / column order
COLUMNS: tuple[str, ...] = (
    "id",
    "serial",
    "firmware",
    "station",
    "created",
    "model",
    *_OFFSET_COLUMNS,
    *_SOFT_COLUMNS,
    *_FLOAT_COLUMNS,
    "sample_count",
    "verdict",
    "reasons",
    "written",
    "source",
    "operator",
    "batch",
    "sensor",
    "inertial",
)
#: text columns newer than the first schema, with the version that added them
_ADDED_TEXT_COLUMNS = ("source", "operator", "batch", "sensor", "inertial")


def make_table(metadata: sa.MetaData, name: str = TABLE_NAME) -> sa.Table:
    import sqlalchemy as sa

    cols: list[sa.Column[Any]] = [
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("serial", sa.BigInteger, nullable=True, index=True),
        sa.Column("firmware", sa.String(32), nullable=True),
        sa.Column("station", sa.String(128), nullable=True),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False, index=True),
        sa.Column("model", sa.Integer, nullable=False),
    ]
    cols += [sa.Column(c, sa.Float, nullable=False) for c in _OFFSET_COLUMNS + _SOFT_COLUMNS]
    cols += [sa.Column(c, sa.Float, nullable=True) for c in _FLOAT_COLUMNS]
    cols += [
        sa.Column("sample_count", sa.Integer, nullable=False),
        sa.Column("verdict", sa.String(16), nullable=False),
        sa.Column("reasons", sa.Text, nullable=False, default=""),
        sa.Column("written", sa.Boolean, nullable=False, default=False),
        sa.Column("source", sa.String(512), nullable=True),  # version 1
        sa.Column("operator", sa.String(128), nullable=True),  # version 3
        sa.Column("batch", sa.String(128), nullable=True, index=True),  # version 3
        sa.Column("sensor", sa.String(8), nullable=True),  # version 4
        sa.Column("inertial", sa.Text, nullable=True),  # version 4
    ]
    return sa.Table(name, metadata, *cols)


def make_version_table(metadata: sa.MetaData) -> sa.Table:
    """The schema version of each records table in the database (one row per table)."""
    import sqlalchemy as sa

    return sa.Table(
        VERSION_TABLE_NAME,
        metadata,
        sa.Column("table_name", sa.String(128), primary_key=True),
        sa.Column("version", sa.Integer, nullable=False),
    )


class RecordStore:
    """Add, list and export calibration records in any SQLAlchemy database."""

    def __init__(self, url: str | None = None, *, table_name: str = TABLE_NAME) -> None:
        import sqlalchemy as sa

        self.url = url or default_url()
        try:
            self._engine = sa.create_engine(self.url, **_engine_options(self.url))
        except sa.exc.ArgumentError as exc:
            raise RecordStoreError(
                f"--records {self.url}: not a database URL ({_reason(exc)})", bad_url=True
            ) from None
        except ImportError as exc:
            raise RecordStoreError(
                f"record store {display_url(self.url)}: its database driver is not installed "
                f"({exc.name or exc})"
            ) from None
        self._metadata = sa.MetaData()
        self.table = make_table(self._metadata, table_name)
        self._versions = make_version_table(self._metadata)
        self._guard("open", self._prepare)

    def _guard(self, what: str, call: Callable[[], T]) -> T:
        import sqlalchemy as sa

        try:
            return call()
        except (sa.exc.SQLAlchemyError, OSError) as exc:
            raise RecordStoreError(
                f"record store {display_url(self.url)}: cannot {what}: {_reason(exc)}"
            ) from exc

    def _prepare(self) -> None:
        """Create the schema, or migrate an older one, unless another process just did."""
        import sqlalchemy as sa

        if self.url.startswith("sqlite:///") and not self.url.startswith("sqlite:///:memory:"):
            Path(self.url.removeprefix("sqlite:///")).parent.mkdir(parents=True, exist_ok=True)
        for attempt in range(_PREPARE_TRIES):
            try:
                self._prepare_once()
                return
            except (sa.exc.OperationalError, sa.exc.ProgrammingError, sa.exc.IntegrityError):
                if attempt + 1 == _PREPARE_TRIES:
                    raise
                time.sleep(0.05 * (attempt + 1))  # another process is creating or migrating

    def schema_version(self) -> int | None:
        """The stored schema's version (None: no table yet; 0: the unversioned first one)."""
        import sqlalchemy as sa

        tables = set(sa.inspect(self._engine).get_table_names())
        if self.table.name not in tables:
            return None
        if VERSION_TABLE_NAME not in tables:
            return 0
        versions = self._versions
        with self._engine.connect() as conn:
            found = conn.execute(
                sa.select(versions.c.version).where(versions.c.table_name == self.table.name)
            ).scalar()
        return 0 if found is None else int(found)

    def _prepare_once(self) -> None:
        import sqlalchemy as sa

        version = self.schema_version()
        if version == SCHEMA_VERSION:
            return
        if version is not None and version > SCHEMA_VERSION:
            raise RecordStoreError(
                f"record store {display_url(self.url)}: schema version {version} was written "
                f"by a newer Compass Studio (this one knows up to {SCHEMA_VERSION})"
            )
        versions = self._versions
        with self._engine.begin() as conn:
            if version is None:
                self._metadata.create_all(conn)
            else:
                versions.create(conn, checkfirst=True)
                # every column a newer version added (1: source; 2: the predicted heading
                # error figures; 3: operator, batch; 4: sensor, inertial), where the older
                # table lacks it
                have = {c["name"] for c in sa.inspect(conn).get_columns(self.table.name)}
                for name in (*_ADDED_TEXT_COLUMNS, *_ADDED_FLOAT_COLUMNS):
                    if name not in have:
                        column = self.table.c[name].type.compile(dialect=conn.dialect)
                        conn.exec_driver_sql(
                            f"ALTER TABLE {self.table.name} ADD COLUMN {name} {column}"
                        )
                for index in self.table.indexes:  # e.g. on batch (version 3)
                    index.create(conn, checkfirst=True)
            conn.execute(sa.delete(versions).where(versions.c.table_name == self.table.name))
            conn.execute(
                sa.insert(versions).values(table_name=self.table.name, version=SCHEMA_VERSION)
            )

    @property
    def dialect(self) -> str:
        return str(self._engine.dialect.name)

    def close(self) -> None:
        self._engine.dispose()

    def __enter__(self) -> RecordStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def drop(self) -> None:
        """Drop the table (tests against a shared server clean up with this)."""
        import sqlalchemy as sa

        self.table.drop(self._engine, checkfirst=True)
        versions = self._versions
        with self._engine.begin() as conn:
            if sa.inspect(conn).has_table(versions.name):
                conn.execute(sa.delete(versions).where(versions.c.table_name == self.table.name))

    def add(self, record: CalibrationRecord) -> int:
        """Store a record; returns its id (RecordStoreError if it could not be stored)."""
        import sqlalchemy as sa

        def insert() -> int:
            with self._engine.begin() as conn:
                result = conn.execute(sa.insert(self.table).values(**_to_row(record)))
                key = result.inserted_primary_key
                if key is None:
                    raise sa.exc.InvalidRequestError("the database returned no id")
                return int(key[0])

        return self._guard("store the record", insert)

    def mark_written(self, record_id: int, written: bool = True) -> None:
        import sqlalchemy as sa

        with self._engine.begin() as conn:
            conn.execute(
                sa.update(self.table).where(self.table.c.id == record_id).values(written=written)
            )

    def list(
        self,
        *,
        serial: int | None = None,
        limit: int | None = None,
        newest_first: bool = True,
        station: str | None = None,
        operator: str | None = None,
        batch: str | None = None,
    ) -> list[CalibrationRecord]:
        """Records, newest first by default, optionally of one unit, station, operator or
        batch only (the filters given must all match)."""
        import sqlalchemy as sa

        query = sa.select(self.table)
        wanted = {"serial": serial, "station": station, "operator": operator, "batch": batch}
        for name, value in wanted.items():
            if value is not None:
                query = query.where(self.table.c[name] == value)
        order = (self.table.c.created.desc(), self.table.c.id.desc())
        if not newest_first:
            order = (self.table.c.created.asc(), self.table.c.id.asc())
        query = query.order_by(*order)
        if limit is not None:
            query = query.limit(limit)

        def select() -> list[CalibrationRecord]:
            with self._engine.connect() as conn:
                return [_from_row(row._mapping) for row in conn.execute(query)]

        return self._guard("read the records", select)

    def export_csv(
        self,
        destination: str | os.PathLike[str] | IO[str],
        *,
        serial: int | None = None,
        station: str | None = None,
        operator: str | None = None,
        batch: str | None = None,
    ) -> int:
        """Write the records (oldest first) as CSV with a header row; returns the row count.
        The filters are those of `list`.

        A path is written atomically (`recording.atomic_open`): it appears only when complete.
        """
        records = self.list(
            serial=serial, newest_first=False, station=station, operator=operator, batch=batch
        )
        if isinstance(destination, str | os.PathLike):
            with atomic_open(destination) as handle:
                return _write_csv(handle, records)
        return _write_csv(destination, records)


def add_record(url: str | None, record: CalibrationRecord) -> int:
    """Store `record` in the store at `url` (None: `default_url()`); returns its id.

    An existing SQLite file at this schema version takes the stdlib path (no SQLAlchemy
    import); anything else opens a `RecordStore`, which creates or migrates the schema."""
    url = url or default_url()
    record_id = _sqlite_insert(url, record)
    if record_id is not None:
        return record_id
    with RecordStore(url) as store:
        return store.add(record)


def _sqlite_insert(url: str, record: CalibrationRecord) -> int | None:
    """Insert through `sqlite3` into a current store; None when it is not one (absent, another
    version, unreadable, locked or read-only before the insert): the caller then takes
    SQLAlchemy's path, which creates or migrates it, or says what is wrong as it always has."""
    path = sqlite_path(url)
    if path is None or "?" in url or not path.is_file():
        return None
    row = _sqlite_values(_to_row(record))
    insert = f"INSERT INTO {TABLE_NAME} ({', '.join(row)}) VALUES ({', '.join('?' for _ in row)})"
    try:
        conn = sqlite3.connect(path, timeout=SQLITE_BUSY_TIMEOUT_S, isolation_level=None)
    except sqlite3.Error:
        return None
    try:
        try:
            conn.execute("BEGIN IMMEDIATE")  # the write lock first: no migration slips in
            found = conn.execute(
                f"SELECT version FROM {VERSION_TABLE_NAME} WHERE table_name = ?", (TABLE_NAME,)
            ).fetchone()
        except sqlite3.Error:
            return None
        if found is None or found[0] != SCHEMA_VERSION:
            return None
        try:
            record_id = conn.execute(insert, tuple(row.values())).lastrowid
            conn.execute("COMMIT")
        except sqlite3.Error as exc:
            raise RecordStoreError(
                f"record store {display_url(url)}: cannot store the record: {_reason(exc)}"
            ) from exc
    finally:
        conn.close()  # an open transaction (not committed) is rolled back
    if record_id is None:
        raise RecordStoreError(f"record store {display_url(url)}: the database returned no id")
    return int(record_id)


def _sqlite_values(row: dict[str, Any]) -> dict[str, Any]:
    """`row` as SQLAlchemy's SQLite dialect binds it: datetimes as its storage text (the
    fields as given, no time zone; `_from_row` reads them back as UTC), booleans as 0/1."""
    out: dict[str, Any] = {}
    for name, value in row.items():
        if isinstance(value, dt.datetime):
            value = (
                f"{value.year:04d}-{value.month:02d}-{value.day:02d} {value.hour:02d}:"
                f"{value.minute:02d}:{value.second:02d}.{value.microsecond:06d}"
            )
        elif isinstance(value, bool):
            value = int(value)
        out[name] = value
    return out


def _to_row(record: CalibrationRecord) -> dict[str, Any]:
    row: dict[str, Any] = {
        "serial": record.serial,
        "firmware": record.firmware,
        "station": record.station,
        "created": record.created,
        "model": record.model,
        "sample_count": record.sample_count,
        "verdict": record.verdict,
        "reasons": record.reasons,
        "written": record.written,
        "source": record.source,
        "operator": record.operator,
        "batch": record.batch,
        "sensor": record.sensor,
        "inertial": record.inertial,
    }
    for name, value in zip(_OFFSET_COLUMNS, record.offset_ut, strict=True):
        row[name] = float(value)
    for name, (i, j) in zip(_SOFT_COLUMNS, _SOFT_INDEX, strict=True):
        row[name] = float(record.soft_iron_inverse[i][j])
    for name in _FLOAT_COLUMNS:
        row[name] = _finite(getattr(record, name))
    if record.id is not None:
        row["id"] = record.id
    return row


def _from_row(row: Any) -> CalibrationRecord:
    six = [float(row[c]) for c in _SOFT_COLUMNS]
    xx, yy, zz, xy, xz, yz = six
    created = row["created"]
    if created.tzinfo is None:  # SQLite returns naive datetimes
        created = created.replace(tzinfo=dt.UTC)
    return CalibrationRecord(
        id=int(row["id"]),
        serial=None if row["serial"] is None else int(row["serial"]),
        firmware=row["firmware"],
        station=row["station"],
        created=created,
        model=int(row["model"]),
        offset_ut=(
            float(row["offset_x_ut"]),
            float(row["offset_y_ut"]),
            float(row["offset_z_ut"]),
        ),
        soft_iron_inverse=((xx, xy, xz), (xy, yy, yz), (xz, yz, zz)),
        sample_count=int(row["sample_count"]),
        verdict=str(row["verdict"]),
        reasons=str(row["reasons"] or ""),
        written=bool(row["written"]),
        source=row["source"],
        operator=row["operator"],
        batch=row["batch"],
        sensor=row["sensor"],
        inertial=row["inertial"],
        **{name: row[name] for name in _FLOAT_COLUMNS},
    )


def _write_csv(handle: IO[str], records: Sequence[CalibrationRecord]) -> int:
    writer = csv.writer(handle)
    writer.writerow(COLUMNS)
    for record in records:
        row = _to_row(record)
        row["id"] = record.id
        row["created"] = record.created.isoformat()
        row["written"] = int(record.written)
        writer.writerow(["" if row[c] is None else row[c] for c in COLUMNS])
    return len(records)


__all__ = [
    "COLUMNS",
    "SCHEMA_VERSION",
    "URL_ENVIRONMENT_VARIABLE",
    "CalibrationRecord",
    "RecordStore",
    "RecordStoreError",
    "add_record",
    "check_url",
    "default_url",
    "display_url",
    "record_from_report",
    "sqlite_path",
    "user_data_dir",
]
