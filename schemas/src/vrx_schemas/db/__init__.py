"""The API's database: SQLAlchemy 2 models (``models``), constraint naming (``base``) and Alembic migrations
(``migrations``, driven through ``migrate``). SQLite is the embedded default, PostgreSQL the production one."""

from vrx_schemas.db.base import NAMING_CONVENTION, Base, metadata, utcnow
from vrx_schemas.db.migrate import current_revision, downgrade, head_revision, upgrade

__all__ = [
    "NAMING_CONVENTION",
    "Base",
    "current_revision",
    "downgrade",
    "head_revision",
    "metadata",
    "upgrade",
    "utcnow",
]
