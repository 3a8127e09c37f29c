//! API errors: an HTTP status and the JSON `{code, message, details}` body, with the stable code
//! for every library error.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use protocol::api::ErrorBody;

use crate::auth::AuthError;
use crate::render::RenderError;

/// An API error: status plus the JSON body.
#[derive(Debug)]
pub struct ApiError {
    pub(super) status: StatusCode,
    pub(super) body: ErrorBody,
}

impl ApiError {
    /// The stable error code.
    pub fn code(&self) -> &str {
        &self.body.code
    }

    /// The message.
    pub fn message(&self) -> &str {
        &self.body.message
    }

    pub(crate) fn new(status: StatusCode, code: &str, message: impl Into<String>) -> Self {
        Self {
            status,
            body: ErrorBody {
                code: code.into(),
                message: message.into(),
                details: serde_json::Value::Null,
            },
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(self.body)).into_response()
    }
}

impl From<AuthError> for ApiError {
    fn from(e: AuthError) -> Self {
        let (status, code) = match e {
            AuthError::Unauthorized => (StatusCode::UNAUTHORIZED, "unauthorized"),
            AuthError::Forbidden(_) => (StatusCode::FORBIDDEN, "forbidden"),
            AuthError::TooManySessions { .. } => {
                (StatusCode::TOO_MANY_REQUESTS, "too_many_sessions")
            }
        };
        ApiError::new(status, code, e.to_string())
    }
}

impl From<RenderError> for ApiError {
    fn from(e: RenderError) -> Self {
        use crate::evaluate::RelightError;
        let (status, code) = match &e {
            RenderError::UnknownEnvironment(_) => (StatusCode::NOT_FOUND, "unknown_environment"),
            RenderError::ImageTooLarge { .. } => {
                (StatusCode::UNPROCESSABLE_ENTITY, "image_too_large")
            }
            RenderError::UnsupportedForMode(_) => {
                (StatusCode::UNPROCESSABLE_ENTITY, "unsupported_for_mode")
            }
            RenderError::EnvironmentUnavailable { .. } => {
                (StatusCode::INTERNAL_SERVER_ERROR, "environment_unavailable")
            }
            RenderError::InvalidEnvironmentParameters(_) => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_environment_parameters",
            ),
            RenderError::UnknownCamera(_) => (StatusCode::NOT_FOUND, "unknown_camera"),
            RenderError::InvalidView(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_view"),
            RenderError::Lighting(RelightError::Lighting(l)) => {
                (StatusCode::UNPROCESSABLE_ENTITY, lighting_code(l))
            }
            RenderError::Lighting(RelightError::Tints { .. } | RelightError::Matrices(_)) => {
                (StatusCode::INTERNAL_SERVER_ERROR, "corrupt_scene")
            }
            RenderError::InvalidOutput(_) => (StatusCode::UNPROCESSABLE_ENTITY, "invalid_output"),
            RenderError::Encode(_) => (StatusCode::INTERNAL_SERVER_ERROR, "encode_failed"),
            RenderError::UnknownMode(_) => (StatusCode::UNPROCESSABLE_ENTITY, "unknown_mode"),
            RenderError::ModeNotBaked { .. } => {
                (StatusCode::UNPROCESSABLE_ENTITY, "mode_not_baked")
            }
            RenderError::ShLighting(l) => {
                use protocol::sh::ShError;
                let code = match l {
                    ShError::UnsupportedOrder(_) => "unsupported_sh_order",
                    ShError::WrongLength { .. } => "sh_length_mismatch",
                    ShError::OrderMismatch { .. } => "sh_order_mismatch",
                    ShError::NotFinite { .. } => "non_finite_value",
                };
                (StatusCode::UNPROCESSABLE_ENTITY, code)
            }
            RenderError::Material(m) => {
                use crate::triple::materials::MaterialError;
                use scenes::brdf::family::MembershipError;
                match m {
                    MaterialError::UnknownMaterial { .. } => {
                        (StatusCode::NOT_FOUND, "unknown_material")
                    }
                    MaterialError::Invalid { .. } => {
                        (StatusCode::UNPROCESSABLE_ENTITY, "invalid_material")
                    }
                    MaterialError::NotInFamily {
                        source: MembershipError::OutOfRange { .. } | MembershipError::OffGrid { .. },
                        ..
                    } => (
                        StatusCode::UNPROCESSABLE_ENTITY,
                        "material_parameter_out_of_range",
                    ),
                    MaterialError::NotInFamily { .. } => {
                        (StatusCode::UNPROCESSABLE_ENTITY, "material_not_in_family")
                    }
                    MaterialError::NotRepresentable { .. } => (
                        StatusCode::UNPROCESSABLE_ENTITY,
                        "material_not_representable",
                    ),
                    MaterialError::Family { .. } => {
                        (StatusCode::INTERNAL_SERVER_ERROR, "family_unavailable")
                    }
                }
            }
        };
        ApiError::new(status, code, e.to_string())
    }
}

fn lighting_code(e: &protocol::LightingError) -> &'static str {
    use protocol::LightingError::*;
    match e {
        UnsupportedResolution(_) => "unsupported_resolution",
        ResolutionMismatch { .. } => "resolution_mismatch",
        TooManyTerms { .. } => "too_many_terms",
        IndexOutOfRange { .. } => "index_out_of_range",
        NonFinite { .. } => "non_finite_value",
        DuplicateIndex { .. } => "duplicate_index",
    }
}
