pub mod features;
pub mod info;
pub mod query;
