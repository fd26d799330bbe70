//! The methods of Table I as configurations of observer, controller and compensation.

use interfaces::config::Method;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObserverKind {
    /// The DIE (10).
    Die,
    /// The linear ESO.
    Eso,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerKind {
    /// IDMPC (24) with the terminal controller (15) inside E_tcs.
    Mpc,
    /// The state feedback (15) everywhere, saturated to U ("FB").
    Feedback,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compensation {
    /// INT: B_f f_hat in the prediction (19a); the MPC input already rejects the disturbance.
    Integrated,
    /// IND: the MPC plans on the nominal model and -H1 f_hat is added to its first input.
    Independent,
    /// No disturbance rejection: f_hat is not used.
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TerminalIngredients {
    /// E_tcs and P4 from the corrected (16) and (18).
    Designed,
    /// CM1: plain Lyapunov P4 and its largest input-admissible level set.
    Cm1,
}

/// One column of Table I.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MethodConfig {
    pub observer: ObserverKind,
    pub controller: ControllerKind,
    pub compensation: Compensation,
    pub terminal: TerminalIngredients,
}

impl MethodConfig {
    pub fn of(m: Method) -> MethodConfig {
        use Compensation::*;
        use ControllerKind::*;
        use ObserverKind::*;
        use TerminalIngredients::*;
        let c = |observer, controller, compensation, terminal| MethodConfig {
            observer,
            controller,
            compensation,
            terminal,
        };
        match m {
            Method::Adrfc => c(Die, Mpc, Integrated, Designed),
            Method::Cm1 => c(Die, Mpc, Integrated, Cm1),
            Method::Cm2 => c(Die, Feedback, Independent, Designed),
            Method::Cm3 => c(Eso, Feedback, Independent, Designed),
            Method::Cm4 => c(Die, Mpc, Independent, Designed),
            Method::Cm5 => c(Eso, Mpc, Independent, Designed),
            Method::Cm6 => c(Die, Mpc, None, Designed),
        }
    }
}
